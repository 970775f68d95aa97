"""Every conversion of starshade_ros.messages survives message -> CDR bytes -> message exactly, so a
core fed through DDS sees the numbers a core fed in-process sees; on the wire every stamp is ROS
time, the scenario epoch's UTC instant plus sim time."""
from datetime import UTC, datetime

import numpy as np
import pytest
import rclpy_messages as build
from rclpy.serialization import deserialize_message, serialize_message

from starshade_msgs_py.topics import ALL_TOPICS, FRAME_FORMATION
from starshade_msgs_py.types import (
    Attitude,
    DeltaVCommand,
    Diagnostic,
    Level,
    RangeMeasurement,
    RelativeAcceleration,
    RelativeState,
    ShearMeasurement,
    StateEstimate,
    TelescopeState,
    ThrusterCommand,
)
from starshade_ros import messages as ros

rng = np.random.default_rng(7)
# The default scenario's epoch, 2026-12-31T23:58:50.816082647Z, in ns since 1970 (not a whole second).
EPOCH = 1_798_761_530_816_082_647


def _cdr(msg):
    return deserialize_message(serialize_message(msg), type(msg))


def _spd(n):
    a = rng.standard_normal((n, n))
    return a @ a.T + n * np.eye(n)


def test_time_roundtrip_is_exact_for_any_ns():
    for t in (0, 1, 999_999_999, 1_000_000_000, 21_600_123_456_789, 2**40 + 17):
        assert ros.from_time(_cdr(build.clock_msg(t, EPOCH)).clock, EPOCH) == t
        assert ros.from_time(_cdr(build.clock_msg(t, 0)).clock, 0) == t


def test_stamps_on_the_wire_are_the_epoch_plus_sim_time():
    clock = _cdr(build.clock_msg(12 * 10**9, EPOCH)).clock
    # 12 s after 23:58:50.816082647 on 2026-12-31 (UTC): 23:59:02.816082647
    day = datetime(2026, 12, 31, tzinfo=UTC).timestamp()
    assert clock.sec == int(day) + 23 * 3600 + 59 * 60 + 2 and clock.nanosec == 816_082_647
    odom = _cdr(build.relative_msg(RelativeState(12 * 10**9, np.zeros(3), np.zeros(3)), EPOCH))
    assert (odom.header.stamp.sec, odom.header.stamp.nanosec) == (clock.sec, clock.nanosec)


@pytest.mark.parametrize('make,to_msg,from_msg', [
    (lambda: TelescopeState(123, rng.standard_normal(3) * 1e11, rng.standard_normal(3) * 3e4),
     build.telescope_msg, ros.telescope_from_msg),
    (lambda: RelativeState(456, np.array([0.123456789012345, -0.7, 38.8e6 + 1e-3]), rng.standard_normal(3) * 1e-2),
     build.relative_msg, ros.relative_from_msg),
    (lambda: RelativeAcceleration(789, rng.standard_normal(3) * 1e-5), build.accel_msg, ros.accel_from_msg),
])
def test_truth_roundtrip(make, to_msg, from_msg):
    x = make()
    y = from_msg(_cdr(to_msg(x, EPOCH)), EPOCH)
    assert y.stamp_ns == x.stamp_ns
    for name in vars(x):
        np.testing.assert_array_equal(getattr(y, name), getattr(x, name))


def test_attitude_roundtrip():
    q = rng.standard_normal(4)
    a = Attitude(5_000_000_000, q / np.linalg.norm(q), rng.standard_normal(3) * 0.03, _spd(3) * 1e-9, _spd(3) * 1e-10)
    b = ros.attitude_from_msg(_cdr(build.attitude_msg(a, EPOCH)), EPOCH)
    for name in ('quaternion', 'body_rate', 'quaternion_cov', 'rate_cov'):
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name))
    assert b.stamp_ns == a.stamp_ns


def test_measurements_roundtrip_and_no_sample_marker():
    s = ShearMeasurement(3_999_876_543, np.array([0.31, -0.42]), _spd(2) * 0.01)
    s2 = ros.shear_from_msg(_cdr(build.shear_msg(s, 5_000_000_000, EPOCH)), EPOCH)
    assert s2.stamp_ns == s.stamp_ns
    np.testing.assert_array_equal(s2.shear, s.shear)
    np.testing.assert_array_equal(s2.covariance, s.covariance)
    r = RangeMeasurement(3_999_000_001, 38.8e6 + 123.25, (500 / 3) ** 2)
    r2 = ros.range_from_msg(_cdr(build.range_msg(r, 5_000_000_000, EPOCH)), EPOCH)
    assert (r2.stamp_ns, r2.range_m, r2.variance) == (r.stamp_ns, r.range_m, r.variance)
    for to_msg, from_msg in ((build.shear_msg, ros.shear_from_msg), (build.range_msg, ros.range_from_msg)):
        marker = _cdr(to_msg(None, 7_000_000_000, EPOCH))
        assert ros.is_no_sample(marker) and from_msg(marker, EPOCH) is None
        assert ros.from_time(marker.header.stamp, EPOCH) == 7_000_000_000
        assert marker.header.frame_id == FRAME_FORMATION


def test_estimate_roundtrip_keeps_exactly_the_published_blocks():
    e = StateEstimate(10**9, rng.standard_normal(3), rng.standard_normal(3), rng.standard_normal(3) * 1e-5, _spd(9))
    back = ros.estimate_from_msgs(*(_cdr(m) for m in build.estimate_msgs(e, EPOCH)), EPOCH)
    assert back.stamp_ns == e.stamp_ns
    view = ros.published_estimate(e)
    for name in ('position', 'velocity', 'acceleration', 'covariance'):
        np.testing.assert_array_equal(getattr(back, name), getattr(view, name))
    # the cross-covariances are what a standard message cannot carry
    assert np.any(e.covariance[0:3, 3:6] != 0) and np.all(view.covariance[0:3, 3:6] == 0)


def test_commands_roundtrip():
    c = DeltaVCommand(42 * 10**9, np.array([1e-3, -2e-3, 5e-4]))
    c2 = ros.delta_v_from_msg(_cdr(build.delta_v_msg(c, EPOCH)), EPOCH)
    assert c2.stamp_ns == c.stamp_ns
    np.testing.assert_array_equal(c2.delta_v, c.delta_v)
    t = ThrusterCommand(42 * 10**9, np.r_[np.zeros(8), np.full(8, 0.0125)])
    msg = _cdr(build.thruster_msg(t, EPOCH))
    assert msg.layout.dim[1].label == 'thruster' and msg.layout.dim[1].size == 16
    assert msg.layout.dim[0].label == f'tick_ns={EPOCH + 42 * 10**9:020d}'     # ROS time, as every stamp
    t2 = ros.thruster_from_msg(msg, 0, EPOCH)
    assert t2.stamp_ns == t.stamp_ns        # the command's own tick, not the receiver's
    np.testing.assert_array_equal(t2.on_times, t.on_times)
    # fixed-width tick label: every command has the same layout size
    assert len(serialize_message(build.thruster_msg(ThrusterCommand(0, t.on_times), 0))) == len(serialize_message(msg))
    foreign = _cdr(build.thruster_msg(t, EPOCH))
    foreign.layout.dim = foreign.layout.dim[1:]
    assert ros.thruster_from_msg(foreign, 7, EPOCH).stamp_ns == 7


def test_diagnostics_roundtrip():
    d = [Diagnostic(9, Level.WARN, 'estimator', 'rejected /sensors/shear: non-finite', {'reason': 'nan', 'n': '3'}),
         Diagnostic(9, Level.OK, 'deadband_controller', 'burn', {'reason': 'inner'})]
    back = ros.diagnostics_from_msg(_cdr(build.diagnostics_msg(d, 9, EPOCH)), EPOCH)
    assert back == d


def test_every_contract_topic_type_is_importable():
    from starshade_ros.node import message_class
    for t in ALL_TOPICS:
        cls = message_class(t.type)
        assert cls.__name__ == t.type.split('/')[-1]
