"""Sensing cores one call at a time against closed forms and a second method: the quaternion
product and rotation-vector quaternion against scipy's rotations, the attitude sensor with zero
noise, the truth history's propagation outside its ticks and its forgetting, the sample timer's
delivery rule at its boundary, the range and shear samples against the draws of a generator with
the same seed. Unit-level: milliseconds each."""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from starshade_msgs_py.params import validate
from starshade_msgs_py.types import NS_PER_S, Attitude, RelativeAcceleration, RelativeState
from starshade_sensing.attitude import AttitudeSensor, quat_multiply, rotation_vector_to_quat
from starshade_sensing.config import (
    ATTITUDE_PARAMS,
    RANGE_PARAMS,
    SHEAR_PARAMS,
    AttitudeSensorConfig,
    RangeConfig,
    ShearConfig,
    TimingConfig,
)
from starshade_sensing.range import RangeSensor
from starshade_sensing.shear import ConservativeShearModel, ErrorCurve, ShearSensor, load_conservative_curve
from starshade_sensing.timing import SampleTimer, TruthHistory

ARCSEC = math.pi / 180 / 3600


def test_quaternion_product_is_the_composition_of_rotations():
    """q ⊗ r applies r first, then q: the same as scipy's Rotation q * r, for random rotations."""
    rng = np.random.default_rng(4)
    for _ in range(20):
        q, r = Rotation.random(random_state=rng), Rotation.random(random_state=rng)
        got = quat_multiply(q.as_quat(), r.as_quat())
        want = (q * r).as_quat()
        assert np.allclose(got * np.sign(got[3]), want * np.sign(want[3]), rtol=0.0, atol=1e-14)


@pytest.mark.parametrize('theta', [[0.3, -1.2, 0.5], [2.0, 1.0, -2.5], [1e-13, -2e-13, 5e-14], [0.0, 0.0, 0.0]])
def test_rotation_vector_quaternion_is_scipys(theta):
    """Large angles, and the first-order branch below 1e-12 rad (exact to ~1e-26 there)."""
    theta = np.array(theta)
    got = rotation_vector_to_quat(theta)
    want = Rotation.from_rotvec(theta).as_quat()
    assert np.allclose(got, want, rtol=0.0, atol=1e-15)


def attitude_sensor(**params) -> AttitudeSensor:
    return AttitudeSensor(AttitudeSensorConfig.from_params(validate(ATTITUDE_PARAMS, params)),
                          np.random.default_rng(9))


def test_attitude_sensor_applies_its_draws_in_body_axes():
    """Measured q = q_true ⊗ δq(θ) with θ the first three normals of the sensor's generator
    (scaled by σ), then the rate with the next three: rebuilt here with scipy from a generator of
    the same seed. The reported covariances are σ²·I."""
    sensor = attitude_sensor()
    cfg = sensor.config
    assert cfg.attitude_sigma_rad == pytest.approx(20 / 3 * ARCSEC, rel=1e-12)
    assert cfg.rate_sigma_rad_s == pytest.approx(math.radians(0.01 / 3), rel=1e-12)
    twin = np.random.default_rng(9)
    true = Rotation.from_euler('zyx', [0.4, -0.2, 1.3])
    rate = np.array([1e-4, -2e-4, math.radians(2.0)])
    m = sensor.observe(Attitude(77, true.as_quat(), rate))
    theta = twin.normal(0.0, cfg.attitude_sigma_rad, 3)
    want = (true * Rotation.from_rotvec(theta)).as_quat()
    assert m.stamp_ns == 77
    assert np.allclose(m.quaternion * np.sign(m.quaternion[3]), want * np.sign(want[3]), rtol=0.0, atol=1e-15)
    assert np.linalg.norm(m.quaternion) == pytest.approx(1.0, abs=1e-15)
    assert np.allclose(m.body_rate, rate + twin.normal(0.0, cfg.rate_sigma_rad_s, 3), rtol=0.0, atol=1e-18)
    assert np.array_equal(m.quaternion_cov, np.eye(3) * cfg.attitude_sigma_rad ** 2)
    assert np.array_equal(m.rate_cov, np.eye(3) * cfg.rate_sigma_rad_s ** 2)


def test_attitude_sensor_renormalises_the_quaternion():
    """A true quaternion 1 % off unit norm comes out unit (the product keeps the input's norm)."""
    m = attitude_sensor().observe(Attitude(0, np.array([0.0, 0.0, 0.0, 1.01]), np.zeros(3)))
    assert np.linalg.norm(m.quaternion) == pytest.approx(1.0, abs=1e-15)


def tick(t_s, p, v, a):
    stamp = int(round(t_s * NS_PER_S))
    return RelativeState(stamp, np.asarray(p, float), np.asarray(v, float)), RelativeAcceleration(stamp, np.asarray(a, float))


def test_truth_history_propagates_outside_its_ticks_with_the_acceleration():
    """Before the first and after the last tick the position is p + v·dt + ½·a·dt² of the nearest
    tick: exact for constant acceleration, here 1 mm/s² over 0.8 s (0.32 mm from the ½a dt² term)."""
    a = np.array([1e-3, -2e-3, 5e-4])
    v0, p0 = np.array([0.01, 0.02, -0.03]), np.array([0.5, -0.4, 3.88e7])

    def truth(t):
        return p0 + v0 * t + 0.5 * a * t * t
    hist = TruthHistory(span_s=10.0)
    for k in (3, 4, 5):
        hist.add(*tick(k, truth(k), v0 + a * k, a))
    for t in (2.2, 5.8, 3.0, 5.0):
        assert np.allclose(hist.position_at(t), truth(t), rtol=0.0, atol=1e-8)


def test_truth_history_forgets_ticks_older_than_its_span():
    """Span 2 s: after ticks 0..5 only 3, 4, 5 remain, so a time before 3 s is propagated from the
    tick at 3 s (its velocity), not interpolated from older ticks: here the velocity of every tick
    is zero while the positions step, so the two differ."""
    hist = TruthHistory(span_s=2.0)
    for k in range(6):
        assert hist.add(*tick(k, [float(k), 0.0, 0.0], np.zeros(3), np.zeros(3))) == float(k)
    assert hist.position_at(1.5)[0] == 3.0
    assert hist.position_at(3.0)[0] == 3.0
    # Inside: the cubic Hermite of zero end velocities, 3u² − 2u³ between 3 and 4.
    assert hist.position_at(3.25)[0] == pytest.approx(3.0 + 3 * 0.25 ** 2 - 2 * 0.25 ** 3, rel=1e-15)


def timing(**params) -> TimingConfig:
    return TimingConfig.from_params(validate(RANGE_PARAMS, params))


def test_sample_timer_schedule_tags_and_delivery_without_jitter():
    """No jitter: sample n is taken at t_first + n·(P + δ) with t_first = first tick + phase,
    tagged at that + delay + bias (integer ns), and delivered at the first tick ≥ taken + delay.
    The first sample (taken at 10.5 s with a 0.5 s phase) is delivered at 12 s, then one per tick."""
    cfg = timing(sample_time_noise_3sigma_s=0.0, **{'dispersion.time_tag_bias_s': 0.03,
                                                   'dispersion.clock_period_error_s': 0.002})
    assert cfg.sample_time_noise_sigma_s == 0.0
    timer = SampleTimer(cfg, np.random.default_rng(1))
    assert timer.true_period_s == pytest.approx(1.002, abs=1e-15)
    got = {k: timer.poll(float(k)) for k in range(10, 16)}
    assert got[10] is None and got[11] is None
    for k, n in ((12, 0), (13, 1), (14, 2), (15, 3)):
        s = got[k]
        taken = 10.5 + n * 1.002
        assert s.index == n and s.true_time_s == pytest.approx(taken, abs=1e-12)
        assert s.tag_ns == round((taken + 1.0 + 0.03) * NS_PER_S)
    assert timer.dropped_samples == 0


def test_sample_timer_delivers_at_the_boundary_tick_and_counts_drops():
    """Phase 0 and delay 1 s, no jitter: sample n (taken at n s) is deliverable exactly at tick
    n + 1 (the comparison allows 1 ns of rounding). A 3 s gap between polls delivers only the newest
    deliverable sample and counts the two older ones dropped."""
    cfg = timing(sample_time_noise_3sigma_s=0.0, sample_phase_s=0.0)
    timer = SampleTimer(cfg, np.random.default_rng(1))
    assert timer.poll(0.0) is None
    assert timer.poll(1.0).index == 0
    assert timer.poll(2.0 - 5e-10).index == 1
    s = timer.poll(5.0)
    assert s.index == 4 and timer.dropped_samples == 2


def test_sample_timer_delivers_a_sample_tagged_at_the_epoch_but_none_tagged_before_it():
    """Phase 0, no delay, no jitter: sample 0 is taken and deliverable at t = 0 and tagged 0 ns,
    a valid stamp, so the first poll delivers it; with the tag biased 0.5 s early it would be
    stamped before the epoch and is never delivered (not counted as a drop either), sample 1
    comes at t = 1 s. A delivery time 1 ns after the tick (the tags' rounding) counts as at it."""
    at_epoch = SampleTimer(timing(sample_time_noise_3sigma_s=0.0, sample_phase_s=0.0, systematic_delay_s=0.0),
                           np.random.default_rng(1))
    s = at_epoch.poll(0.0)
    assert (s.index, s.tag_ns) == (0, 0)
    early = SampleTimer(timing(sample_time_noise_3sigma_s=0.0, sample_phase_s=0.0, systematic_delay_s=0.0,
                               **{'dispersion.time_tag_bias_s': -0.5}), np.random.default_rng(1))
    assert early.poll(0.0) is None
    s = early.poll(1.0)
    assert (s.index, s.tag_ns, early.dropped_samples) == (1, NS_PER_S // 2, 0)
    within_ns = SampleTimer(timing(sample_time_noise_3sigma_s=0.0, sample_phase_s=0.0, systematic_delay_s=1e-9),
                            np.random.default_rng(1))
    assert within_ns.poll(0.0).index == 0


def test_sample_timer_jitter_is_the_first_normal_of_its_generator():
    """The true instant is the schedule plus σ_ε times the generator's normal, drawn per sample."""
    cfg = timing()
    timer = SampleTimer(cfg, np.random.default_rng(21))
    twin = np.random.default_rng(21)
    s = None
    k = 0
    while s is None:
        s = timer.poll(float(k))
        k += 1
    assert s.true_time_s == 0.5 + twin.normal(0.0, cfg.sample_time_noise_sigma_s)
    assert cfg.sample_time_noise_sigma_s == pytest.approx(0.001, rel=1e-12)


def test_range_sample_is_z_at_the_sample_instant_plus_its_own_draw():
    """With the sensor's two child streams rebuilt from the same seed: range = z(t_n) + σ·(the
    error stream's normal), variance σ², tagged as the timer says."""
    cfg = RangeConfig.from_params(validate(RANGE_PARAMS, {'sigma_3_m': 300.0}))
    sensor = RangeSensor(cfg, np.random.default_rng(5))
    timing_twin, error_twin = np.random.default_rng(5).spawn(2)
    timer = SampleTimer(cfg.timing, timing_twin)
    vz, z0 = 2.0, 3.88e7
    for k in range(4):
        m = sensor.observe(*tick(k, [0.1, 0.2, z0 + vz * k], [0.0, 0.0, vz], np.zeros(3)))
        s = timer.poll(float(k))
        assert (m is None) == (s is None)
        if m is not None:
            assert m.stamp_ns == s.tag_ns
            assert m.variance == pytest.approx(100.0 ** 2, rel=1e-12)
            assert m.range_m == pytest.approx(z0 + vz * s.true_time_s + error_twin.normal(0.0, 100.0), abs=1e-6)
    assert sensor.dropped_samples == 0


def test_shear_sample_is_the_truth_plus_the_curve_sigma_at_it():
    """Conservative model, both child streams rebuilt: shear = truth(t_n) + σ(|truth|)·(two
    normals), reported σ² from the curve at the measured offset (or at the truth when asked)."""
    for reported_at in ('measured', 'truth'):
        cfg = ShearConfig.from_params(validate(SHEAR_PARAMS, {'conservative.sigma_reported_at': reported_at}))
        sensor = ShearSensor(cfg, np.random.default_rng(6))
        timing_twin, error_twin = np.random.default_rng(6).spawn(2)
        timer = SampleTimer(cfg.timing, timing_twin)
        curve = load_conservative_curve(0.30)
        xy, vxy = np.array([0.9, -0.3]), np.array([0.01, 0.02])
        for k in range(4):
            m = sensor.observe(*tick(k, [*(xy + vxy * k), 3.88e7], [*vxy, 0.0], np.zeros(3)))
            s = timer.poll(float(k))
            assert (m is None) == (s is None)
            if m is None:
                continue
            true_xy = xy + vxy * s.true_time_s
            sigma = curve.sigma_3_at(float(np.hypot(*true_xy))) / 3.0
            measured = true_xy + sigma * error_twin.standard_normal(2)
            assert m.stamp_ns == s.tag_ns
            assert np.allclose(m.shear, measured, rtol=0.0, atol=1e-12)
            at = true_xy if reported_at == 'truth' else measured
            want = curve.sigma_3_at(float(np.hypot(*at))) / 3.0
            assert np.allclose(m.covariance, np.eye(2) * want ** 2, rtol=1e-12, atol=0.0)
        assert sensor.dropped_samples == 0 and sensor.rejected_samples == 0


def test_shear_sensor_counts_samples_its_model_refuses():
    """A model returning None (the image chain's weak signal) delivers nothing and is counted."""
    class Refusing:
        def measure(self, true_xy, rng):
            return None
    sensor = ShearSensor(ShearConfig.from_params(validate(SHEAR_PARAMS, {})), np.random.default_rng(0))
    sensor.model = Refusing()
    out = [sensor.observe(*tick(k, [0.1, 0.0, 3.88e7], np.zeros(3), np.zeros(3))) for k in range(6)]
    assert out == [None] * 6 and sensor.rejected_samples == 4


def test_error_curve_interpolates_linearly_and_is_scaled_to_its_best():
    """sigma_3_at is the piecewise-linear interpolant, flat beyond the ends; the shipped curve is
    scaled so that its minimum is the configured best 3σ, preserving its shape."""
    curve = ErrorCurve(np.array([0.0, 1.0, 2.0]), np.array([0.5, 0.3, 0.9]))
    assert curve.sigma_3_at(0.25) == pytest.approx(0.45, rel=1e-15)
    assert curve.sigma_3_at(1.5) == pytest.approx(0.6, rel=1e-15)
    assert curve.sigma_3_at(7.0) == 0.9
    a, b = load_conservative_curve(0.30), load_conservative_curve(0.45)
    assert np.array_equal(a.radius_m, b.radius_m)
    assert b.sigma_3_m.min() == pytest.approx(0.45, rel=1e-12)
    assert np.allclose(b.sigma_3_m / a.sigma_3_m, 1.5, rtol=1e-12, atol=0.0)
    model = ConservativeShearModel(ShearConfig.from_params(validate(SHEAR_PARAMS, {'conservative.best_sigma_3_m': 0.45})))
    assert np.array_equal(model.curve.sigma_3_m, b.sigma_3_m)


def test_shear_sample_is_the_hermite_interpolant_between_the_bracketing_ticks():
    """Truth ticks with stepping positions and zero velocities (a motion no constant-acceleration
    extrapolation reproduces): the sample is p_k + (p_{k+1} − p_k)(3u² − 2u³) at its true
    instant, so the two ticks around it must still be held when it is delivered (1 to 2 s later)."""
    cfg = ShearConfig.from_params(validate(SHEAR_PARAMS, {}))
    sensor = ShearSensor(cfg, np.random.default_rng(3))
    assert sensor.config is cfg
    timing_twin, error_twin = np.random.default_rng(3).spawn(2)
    timer = SampleTimer(cfg.timing, timing_twin)
    curve = load_conservative_curve(0.30)
    checked = 0
    for k in range(8):
        m = sensor.observe(*tick(k, [0.1 * k, -0.05 * k, 3.88e7], np.zeros(3), np.zeros(3)))
        s = timer.poll(float(k))
        if s is None:
            continue
        k0 = math.floor(s.true_time_s)
        u = s.true_time_s - k0
        true_xy = np.array([0.1, -0.05]) * (k0 + 3 * u * u - 2 * u ** 3)
        sigma = curve.sigma_3_at(float(np.hypot(*true_xy))) / 3.0
        assert np.allclose(m.shear, true_xy + sigma * error_twin.standard_normal(2), rtol=0.0, atol=1e-12)
        checked += 1
    assert checked == 6


def test_image_model_is_built_from_the_sensor_config(monkeypatch):
    """`sensor_model: image` builds the LOWFS image chain with this sensor's configuration (a
    stand-in records it here: the real chain builds its image library, which takes minutes)."""
    import starshade_sensing.lowfs.sensor as lowfs_sensor

    class StandIn:
        def __init__(self, config):
            self.config = config
    monkeypatch.setattr(lowfs_sensor, 'ImageShearModel', StandIn)
    cfg = ShearConfig.from_params(validate(SHEAR_PARAMS, {'sensor_model': 'image'}))
    sensor = ShearSensor(cfg, np.random.default_rng(0))
    assert isinstance(sensor.model, StandIn) and sensor.model.config is cfg


def test_range_sample_is_the_hermite_interpolant_between_the_bracketing_ticks():
    """As for the shear: z stepping 10 m per tick with zero velocity, no range noise."""
    cfg = RangeConfig.from_params(validate(RANGE_PARAMS, {'sigma_3_m': 0.0}))
    sensor = RangeSensor(cfg, np.random.default_rng(4))
    timer = SampleTimer(cfg.timing, np.random.default_rng(4).spawn(2)[0])
    checked = 0
    for k in range(8):
        m = sensor.observe(*tick(k, [0.0, 0.0, 3.88e7 + 10.0 * k], np.zeros(3), np.zeros(3)))
        s = timer.poll(float(k))
        if s is None:
            continue
        k0 = math.floor(s.true_time_s)
        u = s.true_time_s - k0
        assert m.range_m == pytest.approx(3.88e7 + 10.0 * (k0 + 3 * u * u - 2 * u ** 3), abs=1e-7)
        checked += 1
    assert checked == 6


def test_truth_history_is_exact_for_cubic_motion_on_any_tick_spacing():
    """The cubic Hermite interpolant reproduces a cubic exactly whatever the tick spacing (here
    0.4 s, so the h factors on the velocities matter), in every interval including the last."""
    c0, c1, c2, c3 = np.array([0.3, -0.2, 1e3]), np.array([0.5, 0.2, -0.1]), np.array([0.3, -0.2, 0.1]), 0.7

    def pos(t):
        return c0 + c1 * t + c2 * t ** 2 + c3 * t ** 3
    hist = TruthHistory(span_s=10.0)
    for k in range(4):
        t = 0.4 * k
        hist.add(*tick(t, pos(t), c1 + 2 * c2 * t + 3 * c3 * t ** 2, 2 * c2 + 6 * c3 * t))
    for t in (0.1, 0.5, 0.95, 1.1):
        assert np.allclose(hist.position_at(t), pos(t), rtol=0.0, atol=1e-12), t
    two = TruthHistory(span_s=10.0)
    for t in (0.0, 0.4):
        two.add(*tick(t, pos(t), c1 + 2 * c2 * t + 3 * c3 * t ** 2, 2 * c2 + 6 * c3 * t))
    assert np.allclose(two.position_at(0.3), pos(0.3), rtol=0.0, atol=1e-12)
