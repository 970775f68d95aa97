"""Conservative shear model: Gaussian errors with the position-dependent σ of the shipped curve
scaled to a best 3σ of 0.30 m. Statistics over many samples with tolerances from the sample size."""
import time

import numpy as np
import pytest
from starshade_msgs_py.params import validate
from starshade_msgs_py.types import NS_PER_S, RelativeAcceleration, RelativeState

from starshade_sensing.config import SHEAR_PARAMS, ShearConfig
from starshade_sensing.shear import ShearSensor, load_conservative_curve

N_TICKS = 6000


def sensor(seed=0, **params) -> ShearSensor:
    return ShearSensor(ShearConfig.from_params(validate(SHEAR_PARAMS, params)), np.random.default_rng(seed))


def errors_at(xy, seed=0):
    s = sensor(seed)
    pos = np.array([xy[0], xy[1], 38.8e6])
    errs, reported = [], []
    for k in range(N_TICKS):
        m = s.observe(RelativeState(k * NS_PER_S, pos, np.zeros(3)), RelativeAcceleration(k * NS_PER_S, np.zeros(3)))
        if m is not None:
            errs.append(m.shear - pos[:2])
            reported.append(np.sqrt(m.covariance[0, 0]))
            assert m.covariance[0, 1] == 0.0 and m.covariance[0, 0] == m.covariance[1, 1]
    return np.array(errs), np.array(reported)


def test_shipped_curve_scaled_to_best_0p30():
    curve = load_conservative_curve(0.30)
    assert curve.sigma_3_m.min() == pytest.approx(0.30, rel=1e-12)
    assert np.all(curve.sigma_3_m >= 0.30 - 1e-12)
    assert curve.radius_m[0] == 0.0 and curve.radius_m[-1] >= 1.5
    # held constant beyond the last point
    assert curve.sigma_3_at(5.0) == curve.sigma_3_m[-1]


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
    # the reported σ is the model's σ at the truth
    assert np.allclose(3 * reported, expected, rtol=1e-12)


def test_larger_error_at_larger_offsets():
    e_best, _ = errors_at((0.8, 0.0), seed=1)
    e_far, _ = errors_at((0.0, 1.6), seed=2)
    n = min(e_best.size, e_far.size)
    ratio = e_far.std() / e_best.std()
    assert ratio > 1 + 10 / np.sqrt(2 * n)           # far beyond the sampling noise
    assert 3 * e_best.std() == pytest.approx(0.30 * load_conservative_curve(1.0).sigma_3_at(0.8)
                                             / load_conservative_curve(1.0).sigma_3_m.min(), rel=0.1)


def test_per_sample_cost_is_small():
    s = sensor()
    pos = np.array([0.3, 0.4, 38.8e6])
    t0 = time.perf_counter()
    for k in range(2000):
        s.observe(RelativeState(k * NS_PER_S, pos, np.zeros(3)), RelativeAcceleration(k * NS_PER_S, np.zeros(3)))
    per_tick = (time.perf_counter() - t0) / 2000
    assert per_tick < 200e-6        # ~15 µs measured; generous for a loaded CI machine


def test_deterministic_for_a_seed():
    a, _ = errors_at((0.2, 0.1), seed=5)
    b, _ = errors_at((0.2, 0.1), seed=5)
    assert np.array_equal(a, b)
