"""Range and attitude sensor noise as specified, and the parameter contract of the sensing cores."""
import numpy as np
import pytest

from starshade_msgs_py.params import ParameterError, validate
from starshade_msgs_py.types import NS_PER_S, Attitude, RelativeAcceleration, RelativeState
from starshade_sensing.attitude import AttitudeSensor, quat_multiply
from starshade_sensing.config import (
    ATTITUDE_PARAMS,
    CACHE_ENV_VAR,
    RANGE_PARAMS,
    SHEAR_PARAMS,
    AttitudeSensorConfig,
    RangeConfig,
    ShearConfig,
)
from starshade_sensing.range import RangeSensor

ARCSEC = np.pi / 180 / 3600


def test_range_3sigma_is_500_m():
    sensor = RangeSensor(RangeConfig.from_params(validate(RANGE_PARAMS, {})), np.random.default_rng(1))
    z = 38.8e6
    errs = []
    for k in range(20000):
        m = sensor.observe(RelativeState(k * NS_PER_S, np.array([0.1, 0.0, z]), np.zeros(3)),
                           RelativeAcceleration(k * NS_PER_S, np.zeros(3)))
        if m is not None:
            errs.append(m.range_m - z)
            assert m.variance == pytest.approx((500 / 3) ** 2)
    e = np.array(errs)
    assert abs(3 * e.std() / 500 - 1) < 5 / np.sqrt(2 * e.size)
    assert abs(e.mean()) < 5 * (500 / 3) / np.sqrt(e.size)


def quat_conj(q):
    return np.array([-q[0], -q[1], -q[2], q[3]])


def test_attitude_and_rate_noise_as_specified():
    sensor = AttitudeSensor(AttitudeSensorConfig.from_params(validate(ATTITUDE_PARAMS, {})),
                            np.random.default_rng(2))
    rng = np.random.default_rng(3)
    n = 20000
    angle_err, rate_err = np.empty((n, 3)), np.empty((n, 3))
    for k in range(n):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        rate = np.array([0.0, 0.0, np.deg2rad(2.0)]) + rng.normal(0, 1e-3, 3)
        m = sensor.observe(Attitude(k * NS_PER_S, q, rate))
        assert m.stamp_ns == k * NS_PER_S
        assert np.linalg.norm(m.quaternion) == pytest.approx(1.0)
        d = quat_multiply(quat_conj(q), m.quaternion)          # error rotation in body axes
        d *= np.sign(d[3])
        angle_err[k] = 2 * d[:3]                                # small angle: θ ≈ 2·vector part
        rate_err[k] = m.body_rate - rate
    tol = 5 / np.sqrt(2 * n)
    assert np.all(np.abs(3 * angle_err.std(axis=0) / (20 * ARCSEC) - 1) < tol)
    assert np.all(np.abs(3 * rate_err.std(axis=0) / np.deg2rad(0.01) - 1) < tol)
    assert np.allclose(m.quaternion_cov, np.eye(3) * (20 / 3 * ARCSEC) ** 2)
    assert np.allclose(m.rate_cov, np.eye(3) * np.deg2rad(0.01 / 3) ** 2)


def test_defaults_and_names():
    p = validate(SHEAR_PARAMS, {})
    cfg = ShearConfig.from_params(p)
    assert cfg.sensor_model == 'conservative' and cfg.best_sigma_3_m == 0.30
    assert cfg.timing.sample_period_s == 1.0 and cfg.timing.systematic_delay_s == 1.0
    assert cfg.timing.sample_time_noise_sigma_s == pytest.approx(0.001)
    for name in ('dispersion.clock_period_error_s', 'dispersion.time_tag_bias_s', 'sample_period_s'):
        assert name in p and name in validate(RANGE_PARAMS, {})
    assert RangeConfig.from_params(validate(RANGE_PARAMS, {})).sigma_m == pytest.approx(500 / 3)
    for spec in (*SHEAR_PARAMS, *RANGE_PARAMS, *ATTITUDE_PARAMS):
        assert spec.description
    with pytest.raises(ParameterError):
        validate(SHEAR_PARAMS, {'sensor_model': 'perfect'})
    with pytest.raises(ParameterError):
        ShearConfig.from_params(validate(SHEAR_PARAMS, {'image.library_extent_m': 0.1,
                                                        'image.library_step_m': 0.05}))


def test_cache_dir_resolution(monkeypatch, tmp_path):
    monkeypatch.delenv(CACHE_ENV_VAR, raising=False)
    default = ShearConfig.from_params(validate(SHEAR_PARAMS, {})).cache_dir
    assert str(default).endswith('.cache/starshade/lowfs')
    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path / 'env'))
    assert ShearConfig.from_params(validate(SHEAR_PARAMS, {})).cache_dir == tmp_path / 'env'
    explicit = ShearConfig.from_params(validate(SHEAR_PARAMS, {'image.cache_dir': str(tmp_path / 'p')}))
    assert explicit.cache_dir == tmp_path / 'p'
