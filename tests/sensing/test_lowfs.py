"""LOWFS image-matching sensor: shadow physics, library cache, matching accuracy (noiseless and
noisy), degradation off the pupil, graceful failure on weak signal, performance targets, and the
shipped conservative curve. Libraries live in a per-session temporary cache."""
import json
from dataclasses import replace
from importlib import resources

import numpy as np
import pytest
from starshade_msgs_py.params import validate
from starshade_msgs_py.types import NS_PER_S, RelativeAcceleration, RelativeState

from starshade_sensing.config import SHEAR_PARAMS, ShearConfig
from starshade_sensing.lowfs import optics
from starshade_sensing.lowfs.library import LibrarySpec
from starshade_sensing.lowfs.matcher import match
from starshade_sensing.lowfs.performance import error_vs_radius
from starshade_sensing.lowfs.pupil import PupilGeometry
from starshade_sensing.lowfs.sensor import LowfsCamera, trustworthy
from starshade_sensing.shear import ShearSensor


@pytest.fixture(scope='module')
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp('lowfs_cache')


@pytest.fixture(scope='module')
def red_full(cache):
    """Red band, 10th magnitude, the flight-size library (±1.5 m at 2 cm)."""
    return LowfsCamera.create('red', 1.5, 0.02, cache, 1.0, 10.0, 0.0), None


def test_shadow_depth_and_spot_size():
    blue = optics.BANDS['blue']
    assert blue.radius_m == pytest.approx(15.13, abs=0.01)
    rho = np.linspace(0.0, 1.5, 31)
    in_band = np.abs(optics.field(rho, blue.band_max_m, blue.distance_m, blue.radius_m)) ** 2
    assert in_band.max() < 1e-8                                   # deep shadow in band
    for band in optics.BANDS.values():
        assert 0.6 < optics.spot_fwhm_m(band) < 0.75             # ~9 pixels across 32


def test_quadrature_converged(monkeypatch):
    b = optics.BANDS['green']
    rho = np.array([0.0, 0.7, 2.5])
    u16 = optics.field(rho, b.sensing_center_m, b.distance_m, b.radius_m)
    monkeypatch.setattr(optics, '_NODES', 24)
    u24 = optics.field(rho, b.sensing_center_m, b.distance_m, b.radius_m)
    assert np.abs(u16 - u24).max() < 1e-12


def test_library_layout_and_memory(red_full):
    """Speed is measured by scripts/bench.py; here only what is deterministic: ±1.5 m at 2 cm,
    float32, under the 200 MB budget."""
    cam, _ = red_full
    assert cam.library.images.shape == (151 * 151, cam.renderer.sampling.n_pixels_kept)
    assert cam.library.images.dtype == np.float32
    assert cam.library.nbytes <= 200e6


def test_cache_reused_and_rebuilt_on_change(cache, red_full):
    again = LowfsCamera.create('red', 1.5, 0.02, cache, 1.0, 10.0, 0.0)
    assert not again.library_built
    assert np.array_equal(again.library.images, red_full[0].library.images)
    # photometry does not shape the library: still cached
    assert not LowfsCamera.create('red', 1.5, 0.02, cache, 1.0, 6.0, 0.0).library_built
    base = LibrarySpec('red', 0.3, 0.02)
    changed = [replace(base, step_m=0.03), replace(base, band='green'), replace(base, extent_m=0.32),
               replace(base, pupil=replace(PupilGeometry(), strut_width_m=0.05))]
    assert len({base.key(), *(c.key() for c in changed)}) == 5
    assert LowfsCamera.create('red', 0.3, 0.02, cache, 1.0, 10.0, 0.0).library_built
    assert not LowfsCamera.create('red', 0.3, 0.02, cache, 1.0, 10.0, 0.0).library_built
    assert LowfsCamera.create('red', 0.3, 0.02, cache, 1.0, 10.0, 0.0,
                              replace(PupilGeometry(), strut_width_m=0.05)).library_built


def test_noiseless_recovery_exact_to_refinement(cache):
    cam = LowfsCamera.create('blue', 0.6, 0.02, cache, 1.0, 8.0, 0.0)
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(200):
        xy = rng.uniform(-0.5, 0.5, 2)
        m = match(cam.library, cam.expected_image_e(xy), 0.0, 4.0)
        worst = max(worst, np.abs(m.xy - xy).max())
    assert worst < 1e-3                       # grid step 2 cm; 3×3 refinement leaves < 1 mm


def test_noisy_red_10th_mag_matches_the_table_and_degrades_off_pupil(red_full):
    cam, _ = red_full
    radii = np.array([0.5, 1.45])
    sigma3, robust3, refused, _ = error_vs_radius(cam, radii, 300, np.random.default_rng(2), 1.0)
    assert np.all(refused == 0.0)
    assert 1.6e-2 / 3 < sigma3[0] < 1.6e-2 * 3          # milestone: 1.6 cm median 3σ
    # spot outside the 1.2 m pupil radius; each σ has a ~3 % standard error (600 axis samples)
    assert sigma3[1] > 1.2 * sigma3[0]


def test_reported_covariance_is_consistent(red_full):
    cam, _ = red_full
    rng = np.random.default_rng(3)
    mahal = []
    for _ in range(300):
        xy = rng.uniform(-1.0, 1.0, 2)
        m = cam.observe(xy, rng)
        e = m.xy - xy
        mahal.append(e @ np.linalg.solve(m.covariance, e))
    # χ²(2): mean 2 (standard error of the mean of 300: 0.12)
    assert 2 / 1.25 < np.mean(mahal) < 2 * 1.25


@pytest.mark.parametrize('snr', [0.3, 1.0])
def test_weak_signal_never_confidently_wrong(cache, snr):
    cam = LowfsCamera.create('blue', 0.8, 0.02, cache, 1.0, 8.0, snr)
    assert cam.peak_e < 3.0
    rng = np.random.default_rng(4)
    delivered = 0
    for _ in range(200):
        xy = rng.uniform(-0.5, 0.5, 2)
        m = cam.observe(xy, rng)
        if not trustworthy(m, 1.0):
            continue
        delivered += 1
        e = m.xy - xy
        assert e @ np.linalg.solve(m.covariance, e) < 36      # within 6σ of its own estimate
    if snr < 0.5:
        assert delivered == 0


def test_offsets_outside_the_library_are_refused(cache):
    cam = LowfsCamera.create('red', 0.6, 0.02, cache, 1.0, 6.0, 0.0)
    rng = np.random.default_rng(5)
    assert cam.observe(np.array([0.9, 0.0]), rng) is None
    assert cam.observe(np.array([0.2, -1.0]), rng) is None
    assert cam.observe(np.array([0.2, -0.3]), rng) is not None


def test_shear_sensor_image_model_end_to_end(cache):
    params = validate(SHEAR_PARAMS, {'sensor_model': 'image', 'image.band': 'red', 'image.star_magnitude': 8.0,
                                     'image.library_extent_m': 0.8, 'image.cache_dir': str(cache)})
    sensor = ShearSensor(ShearConfig.from_params(params), np.random.default_rng(6))
    v = np.array([2e-3, -1e-3, 0.0])
    p0 = np.array([-0.2, 0.3, 38.8e6])
    z = []
    for k in range(60):
        m = sensor.observe(RelativeState(k * NS_PER_S, p0 + v * k, v), RelativeAcceleration(k * NS_PER_S, np.zeros(3)))
        if m is not None:
            truth = p0[:2] + v[:2] * (m.stamp_ns / NS_PER_S)      # no timing dispersion: tag ≈ true time
            e = m.shear - truth
            z.append(e @ np.linalg.solve(m.covariance, e))
    assert len(z) >= 57 and sensor.rejected_samples == 0
    assert np.mean(z) < 4


def test_shipped_curve_agrees_with_a_coarse_regeneration(cache):
    shipped = json.loads(resources.files('starshade_sensing.data').joinpath('conservative_curve.json').read_text())
    assert 'scripts/lowfs_performance.py' in shipped['command']
    radius, sigma3 = np.array(shipped['radius_m']), np.array(shipped['sigma_3_m'])
    cam = LowfsCamera.create('blue', 2.2, 0.04, cache, 1.0, 8.0, 0.0)
    radii = np.array([0.0, 0.4, 0.8, 1.2, 1.6, 2.0])
    _, coarse, _, _ = error_vs_radius(cam, radii, 150, np.random.default_rng(7), 1.0)
    ref = np.interp(radii, radius, sigma3)
    assert np.all(np.abs(coarse / ref - 1) < 0.3)       # robust σ from 300 axis samples: ~7 % noise
    # shape: best in the middle of the pupil, markedly worse once the spot leaves it
    for curve in (coarse, ref):
        assert curve[[4, 5]].mean() > 1.4 * curve[2]
