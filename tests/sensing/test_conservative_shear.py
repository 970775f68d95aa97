"""Conservative shear model: Gaussian errors with the position-dependent σ of the shipped curve
scaled to a best 3σ of 0.30 m. Statistics over many samples with tolerances from the sample size.
Its cost per sample is measured by scripts/bench.py (`shear_and_range_observe`), not asserted here."""
import numpy as np
import pytest
from scipy.integrate import trapezoid

from starshade_msgs_py.params import validate
from starshade_msgs_py.types import NS_PER_S, RelativeAcceleration, RelativeState
from starshade_sensing.config import SHEAR_PARAMS, ShearConfig
from starshade_sensing.shear import ShearSensor, load_conservative_curve

N_TICKS = 6000


def sensor(seed=0, **params) -> ShearSensor:
    return ShearSensor(ShearConfig.from_params(validate(SHEAR_PARAMS, params)), np.random.default_rng(seed))


def errors_at(xy, seed=0):
    """Errors of N_TICKS samples at a fixed offset, and (measured offset, reported σ) pairs."""
    s = sensor(seed)
    pos = np.array([xy[0], xy[1], 38.8e6])
    errs, reported = [], []
    for k in range(N_TICKS):
        m = s.observe(RelativeState(k * NS_PER_S, pos, np.zeros(3)), RelativeAcceleration(k * NS_PER_S, np.zeros(3)))
        if m is not None:
            errs.append(m.shear - pos[:2])
            reported.append((np.hypot(*m.shear), np.sqrt(m.covariance[0, 0])))
            assert m.covariance[0, 1] == 0.0 and m.covariance[0, 0] == m.covariance[1, 1]
    return np.array(errs), np.array(reported)


def test_shipped_curve_scaled_to_best_0p30():
    curve = load_conservative_curve(0.30)
    assert curve.sigma_3_m.min() == pytest.approx(0.30, rel=1e-12)
    assert np.all(curve.sigma_3_m >= 0.30 - 1e-12)
    assert curve.radius_m[0] == 0.0 and curve.radius_m[-1] >= 1.5
    # held constant beyond the last point
    assert curve.sigma_3_at(5.0) == curve.sigma_3_m[-1]


def test_curve_lookup_is_numpy_interp_bit_for_bit():
    # the per-sample lookup runs on plain floats; numpy.interp is the reference it must equal
    curve = load_conservative_curve(0.30)
    r = curve.radius_m
    x = np.concatenate([np.linspace(-0.5, r[-1] + 1.0, 20001), r, np.nextafter(r, np.inf), np.nextafter(r, -np.inf)])
    assert np.array_equal([curve.sigma_3_at(v) for v in x], np.interp(x, r, curve.sigma_3_m))
    assert np.isnan(curve.sigma_3_at(np.nan))


@pytest.mark.parametrize('radius', [0.0, 0.8, 1.6])
def test_error_statistics_follow_the_curve(radius):
    curve = load_conservative_curve(0.30)
    e, reported = errors_at((radius / np.sqrt(2), -radius / np.sqrt(2)), seed=int(radius * 10))
    n = e.size
    sigma3 = 3 * e.std()
    expected = curve.sigma_3_at(radius)
    # relative standard error of a sample σ is 1/√(2n); 5 standard errors
    assert abs(sigma3 / expected - 1) < 5 / np.sqrt(2 * n)
    assert sigma3 > 0.30 * (1 - 5 / np.sqrt(2 * n))
    assert abs(e.mean(axis=0)).max() < 5 * expected / 3 / np.sqrt(n / 2)
    # the reported σ is the curve at the measured offset (the flight software cannot know the truth)
    measured_radius, sigma = reported.T
    assert np.allclose(3 * sigma, [curve.sigma_3_at(r) for r in measured_radius], rtol=1e-12)


def test_reported_sigma_near_the_centre_under_reports_as_the_curve_predicts():
    """At the centre the curve has its local maximum, so σ read at the (noisy) measured offset
    is smaller than the true error σ there: its mean matches the curve averaged over the
    measured offsets' distribution (Rayleigh with the true σ), computed here by quadrature."""
    curve = load_conservative_curve(0.30)
    _, reported = errors_at((0.0, 0.0), seed=4)
    sigma_true = curve.sigma_3_at(0.0) / 3
    r = np.linspace(0.0, 8 * sigma_true, 4001)
    rayleigh = r / sigma_true ** 2 * np.exp(-r ** 2 / (2 * sigma_true ** 2))
    expected = trapezoid(rayleigh * np.array([curve.sigma_3_at(x) / 3 for x in r]), r)
    sigma = reported[:, 1]
    assert sigma.mean() < sigma_true
    assert abs(sigma.mean() - expected) < 5 * sigma.std() / np.sqrt(sigma.size)


def test_larger_error_at_larger_offsets():
    e_best, _ = errors_at((0.8, 0.0), seed=1)
    e_far, _ = errors_at((0.0, 1.6), seed=2)
    n = min(e_best.size, e_far.size)
    ratio = e_far.std() / e_best.std()
    assert ratio > 1 + 10 / np.sqrt(2 * n)           # far beyond the sampling noise
    assert 3 * e_best.std() == pytest.approx(0.30 * load_conservative_curve(1.0).sigma_3_at(0.8)
                                             / load_conservative_curve(1.0).sigma_3_m.min(), rel=0.1)


def test_deterministic_for_a_seed():
    a, _ = errors_at((0.2, 0.1), seed=5)
    b, _ = errors_at((0.2, 0.1), seed=5)
    assert np.array_equal(a, b)


def test_same_stream_same_normalised_errors_on_another_trajectory():
    """Common random numbers across scenarios: sample n of two runs with the same seed draws the
    same standard normals, whatever the trajectory, so paired comparisons see the same noise."""
    a, b = sensor(seed=9), sensor(seed=9)
    curve = load_conservative_curve(0.30)
    for k in range(200):
        pa = np.array([0.1, 0.2, 38.8e6])
        pb = np.array([-0.5, 0.9, 38.8e6])
        ma = a.observe(RelativeState(k * NS_PER_S, pa, np.zeros(3)), RelativeAcceleration(k * NS_PER_S, np.zeros(3)))
        mb = b.observe(RelativeState(k * NS_PER_S, pb, np.zeros(3)), RelativeAcceleration(k * NS_PER_S, np.zeros(3)))
        assert (ma is None) == (mb is None)
        if ma is not None:
            assert ma.stamp_ns == mb.stamp_ns
            # the error is σ(true offset) × the shared normals (positions held still here, so the
            # sample instant does not matter)
            za = (ma.shear - pa[:2]) / (curve.sigma_3_at(np.hypot(*pa[:2])) / 3)
            zb = (mb.shear - pb[:2]) / (curve.sigma_3_at(np.hypot(*pb[:2])) / 3)
            assert np.allclose(za, zb, rtol=0, atol=1e-9)
