"""LOWFS image-matching sensor.

Sensed shadow, library cache, matching accuracy (noiseless and noisy) against an independent
prediction, degradation off the pupil, graceful failure on weak signal, the photon budget's
parts, and the README's numbers. Libraries live in a per-session temporary cache. The
star-magnitude photon levels of the optimised occulters leave well under one electron at the
spot (docs/lowfs.md), so the matching tests set the spot's brightness directly: 5 per pixel at
the peak, the seeds' flight expectation ("Arago spot SNR 5/pixel in FWHM").
"""
import json
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from starshade_msgs_py.params import validate
from starshade_msgs_py.types import NS_PER_S, RelativeAcceleration, RelativeState
from starshade_sensing.config import SHEAR_PARAMS, ShearConfig
from starshade_sensing.lowfs import occulter, optics, photometry
from starshade_sensing.lowfs.library import LibrarySpec, tabulated_profile
from starshade_sensing.lowfs.matcher import match
from starshade_sensing.lowfs.performance import analytic_case, analytic_sigma_3_m, error_vs_radius, spot_snr_for
from starshade_sensing.lowfs.pupil import PupilGeometry
from starshade_sensing.lowfs.sensor import LowfsCamera, trustworthy
from starshade_sensing.shear import ShearSensor

ROOT = Path(__file__).resolve().parents[2]
SEED_SPOT_SNR = 5.0


@pytest.fixture(scope='module')
def cache(tmp_path_factory):
    """Per-module library cache."""
    return tmp_path_factory.mktemp('lowfs_cache')


@pytest.fixture(scope='module')
def red_full(cache):
    """Red band, spot SNR 5, the flight-size library (±1.5 m at 2 cm)."""
    return LowfsCamera.create('red', 1.5, 0.02, cache, 1.0, 10.0, SEED_SPOT_SNR)


def test_spot_fwhm_is_the_half_maximum():
    """`spot_fwhm_m` finds the half-maximum crossing.

    The sensed intensity at FWHM/2 is half the peak: the crossing is located by bisection to
    1e-7 m, where the profile's slope (< 10 per m, relative) makes the ratio exact to < 1e-5.
    """
    for name, band in optics.BANDS.items():
        fwhm = optics.spot_fwhm_m(name)
        i0, ih = optics.intensity_profile(band, np.array([0.0, 0.5 * fwhm]))
        assert ih / i0 == pytest.approx(0.5, abs=1e-5)


def test_sensing_quadrature_converged():
    """2 Gauss nodes per 2 cm cell (the sensed shadow) against 4 (the design's).

    < 1e-6 relative on the sensing-band field, far below photon noise.
    """
    b = optics.BANDS['blue']
    p = occulter.load_profile('blue')
    rho = np.array([0.0, 0.7, 2.5, 5.0])
    for lam in b.sensing_wavelengths_m()[[0, -1]]:
        u2 = p.field(rho, lam, b.distance_m, optics.SENSING_NODES_PER_CELL)
        u4 = p.field(rho, lam, b.distance_m, 4)
        assert np.abs(u2 - u4).max() < 1e-6 * np.abs(u4).max()


def test_tabulated_profile_spline():
    """The renderer's 1 mm table against the Fresnel integrals themselves.

    The table evaluates the integrals every 4 mm and interpolates by a cubic spline; midway
    between the knots, where a spline errs most, it is within 1e-5 of the spot peak.
    """
    table = tabulated_profile('green', 3001)
    mid = np.arange(2, 3001, 4)[::25]                 # 30 points from 2 mm to 2.9 m
    exact = optics.intensity_profile(optics.BANDS['green'], mid * 1e-3)
    assert np.abs(table[mid] - exact).max() < 1e-5 * table[0]


def test_sensing_weights_and_vega_zero_points():
    """Zero points and electron weights.

    The V zero point of Bessell et al. (1998) comes back from the interpolation; the electron
    weights are the trapezoid rule times flux × efficiency × QE.
    """
    v_photons = 3.631e-9 * 5450.0 / (photometry.H_ERG_S * photometry.C_ANGSTROM_S)
    assert photometry.vega_photon_flux(np.array(0.545e-6)) == pytest.approx(v_photons, rel=1e-12)
    efficiency = photometry.OPTICS_EFFICIENCY
    assert efficiency == pytest.approx(0.98 ** 20 * 0.99 ** 4 * 0.95 * 0.9, rel=1e-15)
    b = optics.BANDS['green']
    lams = b.sensing_wavelengths_m()
    w = optics.sensing_weights(b)
    assert w.sum() == pytest.approx(1.0, abs=1e-15)
    ratio = w[0] / w[-1]        # trapezoid end weights equal: the ratio is the spectral one
    expected = (photometry.vega_photon_flux(lams[0]) * photometry.quantum_efficiency(lams[0])
                / (photometry.vega_photon_flux(lams[-1]) * photometry.quantum_efficiency(lams[-1])))
    assert ratio == pytest.approx(expected, rel=1e-12)
    lo, hi = b.sensing_band_m
    assert (lo, hi) == (b.band_max_m, b.band_max_m + 100e-9)


def test_library_layout_and_memory(red_full):
    """Speed is measured by scripts/bench.py.

    Here only what is deterministic: ±1.5 m at 2 cm, float32, under the 200 MB budget.
    """
    cam = red_full
    assert cam.library.images.shape == (151 * 151, cam.renderer.sampling.n_pixels_kept)
    assert cam.library.images.dtype == np.float32
    assert cam.library.nbytes <= 200e6


def test_cache_reused_and_rebuilt_on_change(cache, red_full):
    """Same key: loaded; any shaping parameter changed: rebuilt."""
    again = LowfsCamera.create('red', 1.5, 0.02, cache, 1.0, 10.0, SEED_SPOT_SNR)
    assert not again.library_built
    assert np.array_equal(again.library.images, red_full.library.images)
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
    """Noiseless images are matched to < 1 mm (the 2 cm grid, refined)."""
    cam = LowfsCamera.create('blue', 0.6, 0.02, cache, 1.0, 8.0, SEED_SPOT_SNR)
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(200):
        xy = rng.uniform(-0.5, 0.5, 2)
        m = match(cam.library, cam.expected_image_e(xy), 0.0, 4.0)
        worst = max(worst, np.abs(m.xy - xy).max())
    assert worst < 1e-3                       # grid step 2 cm; 3×3 refinement leaves < 1 mm


def _predicted_sigma_m(cam, xy, h=1e-3):
    """Independent prediction of the per-axis σ of an unweighted least-squares fit of offset and amplitude.

    The sandwich covariance from finite differences of the renderer (not the library) and the
    Poisson + read variance of each pixel.
    """
    def img(p):
        return cam.renderer.render(np.asarray(p, float).reshape(1, 2))[0].astype(float)

    k = cam.peak_e
    jac = np.stack([k * (img(xy + np.array([h, 0.0])) - img(xy - np.array([h, 0.0]))) / (2 * h),
                    k * (img(xy + np.array([0.0, h])) - img(xy - np.array([0.0, h]))) / (2 * h), img(xy)], axis=1)
    var = k * img(xy) + photometry.background_variance_e2(cam.exposure_s)
    a_inv = np.linalg.inv(jac.T @ jac)
    cov = a_inv @ (jac.T @ (var[:, None] * jac)) @ a_inv
    return np.sqrt(0.5 * np.trace(cov[:2, :2]))


def test_noisy_precision_matches_the_independent_prediction_and_degrades_off_pupil(red_full):
    """Monte Carlo RMS error against the renderer sandwich prediction at 0.5 m.

    300 trials × 2 axes give σ to 1/√(2·600) = 2.9 %; the tolerance is 4 standard errors plus 3
    % for the matcher's grid refinement and equalisation: ±15 %. Off the pupil (1.45 m) the spot
    leaves the aperture and the error grows (measured 1.4×; bound 1.2×, 5 standard errors
    below).
    """
    cam = red_full
    rng = np.random.default_rng(2)
    radii = np.array([0.5, 1.45])
    sigma3, _, refused, _ = error_vs_radius(cam, radii, 300, rng, 1.0)
    pred = np.mean([_predicted_sigma_m(cam, 0.5 * np.array([np.cos(t), np.sin(t)]))
                    for t in np.linspace(0, 2 * np.pi, 12, endpoint=False)])
    assert sigma3[0] / 3.0 == pytest.approx(pred, rel=0.15)
    assert refused[0] == 0.0
    assert sigma3[1] > 1.2 * sigma3[0]


def test_reported_covariance_is_consistent(red_full):
    """Mahalanobis distances of 300 matches follow χ²(2).

    Mean 2, standard error 2/√300 = 0.115; two-sided at 4 standard errors: 2 ± 0.46 (a
    covariance too large or too small by 25 % fails).
    """
    cam = red_full
    rng = np.random.default_rng(3)
    mahal = []
    for _ in range(300):
        xy = rng.uniform(-1.0, 1.0, 2)
        m = cam.observe(xy, rng)
        e = m.xy - xy
        mahal.append(e @ np.linalg.solve(m.covariance, e))
    assert abs(np.mean(mahal) - 2.0) < 4 * 2.0 / np.sqrt(300)


@pytest.mark.parametrize('snr, min_delivered', [(0.3, 0), (1.0, 0), (3.0, 190)])
def test_weak_signal_never_confidently_wrong(cache, snr, min_delivered):
    """Weak signal: refused, or reported with an honest covariance.

    Below the matcher's 3 e⁻ floor (SNR 0.3: 0.65 e⁻) nothing is delivered; near it (SNR 1:
    2.6 e⁻) whatever is delivered lies within 6σ
    of its own estimate; well above it (SNR 3: ~11 e⁻) at least 95 % of 200 samples are
    delivered and their Mahalanobis distances follow χ²(2) two-sided (mean 2 ± 4·2/√n: a
    covariance too large fails as well as one too small).
    """
    cam = LowfsCamera.create('blue', 0.8, 0.02, cache, 1.0, 8.0, snr)
    rng = np.random.default_rng(4)
    mahal = []
    for _ in range(200):
        xy = rng.uniform(-0.5, 0.5, 2)
        m = cam.observe(xy, rng)
        if not trustworthy(m, 1.0):
            continue
        e = m.xy - xy
        mahal.append(e @ np.linalg.solve(m.covariance, e))
    assert all(d < 36 for d in mahal)                         # within 6σ of its own estimate
    if snr < 0.5:
        assert not mahal
    assert len(mahal) >= min_delivered
    if min_delivered:
        assert abs(np.mean(mahal) - 2.0) < 4 * 2.0 / np.sqrt(len(mahal))


def test_offsets_outside_the_library_are_refused(cache):
    """Beyond the library (0.6 m) nothing is reported; inside, a match."""
    cam = LowfsCamera.create('red', 0.6, 0.02, cache, 1.0, 6.0, SEED_SPOT_SNR)
    rng = np.random.default_rng(5)
    assert cam.observe(np.array([0.9, 0.0]), rng) is None
    assert cam.observe(np.array([0.2, -1.0]), rng) is None
    assert cam.observe(np.array([0.2, -0.3]), rng) is not None


def test_shear_sensor_image_model_end_to_end(cache):
    """60 ticks at 1 Hz, no timing dispersion.

    At least 57 samples delivered (the clock model may drop or merge a few), none refused, and
    Mahalanobis distances with mean 2 ± 4·2/√57.
    """
    params = validate(SHEAR_PARAMS, {'sensor_model': 'image', 'image.band': 'red',
                                     'image.spot_snr': SEED_SPOT_SNR,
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
    assert abs(np.mean(z) - 2.0) < 4 * 2.0 / np.sqrt(len(z))


def test_magnitude_photon_budget_from_its_parts(cache):
    """The camera's spot electrons at a star magnitude are the product of the parts.

    Vega flux × efficiency × QE over the sensing band × the sensed spot contrast × pixel area.
    """
    cam = LowfsCamera.create('green', 0.3, 0.02, cache, 1.0, 8.0, 0.0)
    b = optics.BANDS['green']
    lams = b.sensing_wavelengths_m()
    per_m2 = float(photometry.trapezoid_weights(lams) @ (photometry.vega_photon_flux(lams) * 1e14
                                                          * photometry.OPTICS_EFFICIENCY
                                                          * photometry.quantum_efficiency(lams)))
    expected = per_m2 * 10 ** (-0.4 * 8.0) * optics.spot_contrast('green') * 0.075 ** 2
    assert cam.peak_e == pytest.approx(expected, rel=1e-12)
    case = analytic_case(b, 8.0, b.sensing_band_m)
    assert case['spot_peak_e'] == pytest.approx(cam.peak_e, rel=1e-6)
    # analytic_case samples the spot at 2 mm, the camera at 1 mm: FWHM and area agree to < 1 %
    assert case['analytic_3sigma_cm'] == pytest.approx(100 * analytic_sigma_3_m(cam), rel=1e-2)


def _readme_triple(text, prefix):
    found = re.search(re.escape(prefix) + r'\s+([0-9.e-]+) / ([0-9.e-]+) / ([0-9.e-]+)', text)
    assert found, f'README: "{prefix}" not found'
    return [float(g) for g in found.groups()]


def test_readme_and_generated_results_agree_with_the_code():
    """README numbers = generated results = the code.

    The README's LOWFS numbers are those of the generated results (docs/lowfs_results/, made by
    scripts/lowfs_performance.py) to the digits quoted, and the generated results' deterministic
    parts (spot contrast, analytic 3σ) are what the code gives now (1e-6: no Monte Carlo in them).
    """
    text = ' '.join((ROOT / 'README.md').read_text().split())
    order = ('blue', 'green', 'red')
    magnitude = json.loads((ROOT / 'docs/lowfs_results/magnitude/lowfs_performance.json').read_text())
    snr5 = json.loads((ROOT / 'docs/lowfs_results/snr5/lowfs_performance.json').read_text())
    contrast = _readme_triple(text, 'sensing-band spot contrast')
    mc = _readme_triple(text, 'pixel) the Monte Carlo gives')
    analytic = _readme_triple(text, 'the analytic 3·FWHM/(π·SNR)')
    for i, name in enumerate(order):
        assert contrast[i] == pytest.approx(optics.spot_contrast(name), rel=0.06)      # 2 digits
        assert mc[i] == pytest.approx(snr5[name]['median_3sigma_cm'], abs=0.051)
        assert analytic[i] == pytest.approx(snr5[name]['analytic_3sigma_cm'], abs=0.051)
        assert magnitude[name]['median_3sigma_cm'] is None            # "delivers nothing"
        assert magnitude[name]['sensing_spot_contrast'] == pytest.approx(optics.spot_contrast(name), rel=1e-6)
        band = optics.BANDS[name]
        peak = photometry.peak_electrons_from_snr(SEED_SPOT_SNR, 1.0)
        snr = spot_snr_for(band, peak, 0.075, 1.0)
        assert snr5[name]['analytic_3sigma_cm'] == pytest.approx(
            300 * photometry.analytic_sigma_m(snr, optics.spot_fwhm_m(name), np.pi), rel=1e-6)
        case = analytic_case(band, magnitude[name]['magnitude'], band.sensing_band_m)
        assert case['spot_peak_e'] < 1e-4                               # "< 1e-4 e⁻ per pixel"
