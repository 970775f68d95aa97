"""starshade_msgs_py.cdr (what the nodes publish) writes exactly the bytes rclpy's serializer writes
for the rclpy message tests/helpers/rclpy_messages.py builds from the same dataclass (the second,
independent method: rmw's own CDR encoder), for every builder, over random inputs: extreme magnitudes, signed zeros, NaN and
infinities, stamps across the int32 seconds range, diagnostics with strings of every length
modulo 4, non-ASCII text, no statuses and statuses without values.

rmw (Fast-CDR) skips alignment padding without writing it, so rclpy's padding bytes are whatever
the buffer held (seen: b'Y'); ours are zero. rclpy's bytes are therefore compared after rosbags'
decoder and encoder (a third implementation, which zeroes padding) rewrote them, with the same
length and every byte outside rosbags' zeroed positions unchanged."""
import math

import numpy as np
import pytest
import rclpy_messages as build
from rclpy.serialization import serialize_message
from rosbags.typesys import Stores, get_typestore

from starshade_msgs_py import cdr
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

rng = np.random.default_rng(20261215)
CASES = 40
EPOCH = 1_798_761_600 * 10**9 + 17      # a ROS time of sim time 0 (2027): UNIX-epoch-sized stamps
SPECIALS = np.array([0.0, -0.0, math.nan, math.inf, -math.inf, 5e-324, -1.7976931348623157e308, 1.0])


def _values(shape):
    """Random float64s over many magnitudes, about one in eight a special value."""
    x = rng.standard_normal(shape) * 10.0 ** rng.integers(-30, 30, shape)
    special = rng.random(shape) < 0.125
    return np.where(special, rng.choice(SPECIALS, shape), x)


def _stamp():
    """Sim times: whole ticks, arbitrary nanoseconds, up to ~10 years after EPOCH."""
    return int(rng.choice([rng.integers(0, 10**6) * 10**9, rng.integers(0, 3 * 10**8) * 10**9 +
                           rng.integers(0, 10**9), rng.integers(0, 10**14)]))


def _text():
    """A string of 0 to 11 characters (every length modulo 4), sometimes with non-ASCII ones."""
    alphabet = [*'abcdefghij _:=.0123456789', 'σ', 'Δ', '→', '✓']
    return ''.join(rng.choice(alphabet, int(rng.integers(0, 12))))


TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def _same(raw, msg):
    theirs = bytes(serialize_message(msg))
    name = f'{type(msg).__module__.split(".")[0]}/msg/{type(msg).__name__}'
    zero_padded = bytes(TYPESTORE.serialize_cdr(TYPESTORE.deserialize_cdr(theirs, name), name))
    assert len(zero_padded) == len(theirs)
    assert all(a in (b, 0) for a, b in zip(zero_padded, theirs, strict=True)), 'rosbags changed data'
    assert raw == zero_padded


@pytest.mark.parametrize('case', range(CASES))
def test_truth_and_attitude_bytes_equal_rclpy(case):
    t = _stamp()
    telescope = TelescopeState(t, _values(3), _values(3))
    relative = RelativeState(t, _values(3), _values(3))
    accel = RelativeAcceleration(t, _values(3))
    attitude = Attitude(t, _values(4), _values(3), _values((3, 3)), _values((3, 3)))
    _same(cdr.clock_cdr(t, EPOCH), build.clock_msg(t, EPOCH))
    _same(cdr.telescope_cdr(telescope, EPOCH), build.telescope_msg(telescope, EPOCH))
    _same(cdr.relative_cdr(relative, EPOCH), build.relative_msg(relative, EPOCH))
    _same(cdr.accel_cdr(accel, EPOCH), build.accel_msg(accel, EPOCH))
    _same(cdr.attitude_cdr(attitude, EPOCH), build.attitude_msg(attitude, EPOCH))
    if case == 0:       # the attitude sensor's default covariances
        plain = Attitude(t, _values(4), _values(3))
        _same(cdr.attitude_cdr(plain, EPOCH), build.attitude_msg(plain, EPOCH))


@pytest.mark.parametrize('case', range(CASES))
def test_measurement_and_gnc_bytes_equal_rclpy(case):
    t, tick = _stamp(), _stamp()
    shear = ShearMeasurement(t, _values(2), _values((2, 2)))
    range_ = RangeMeasurement(t, float(_values(())), float(_values(())))
    for measurement, to_cdr, to_msg in ((shear, cdr.shear_cdr, build.shear_msg), (range_, cdr.range_cdr, build.range_msg)):
        _same(to_cdr(measurement, tick, EPOCH), to_msg(measurement, tick, EPOCH))
        _same(to_cdr(None, tick, EPOCH), to_msg(None, tick, EPOCH))
    estimate = StateEstimate(t, _values(3), _values(3), _values(3), _values((9, 9)))
    for raw, msg in zip(cdr.estimate_cdrs(estimate, EPOCH), build.estimate_msgs(estimate, EPOCH), strict=True):
        _same(raw, msg)
    delta_v = DeltaVCommand(t, _values(3) if case % 2 else np.zeros(3))
    _same(cdr.delta_v_cdr(delta_v, EPOCH), build.delta_v_msg(delta_v, EPOCH))
    thrusters = ThrusterCommand(t, _values(16) if case % 2 else np.zeros(16))
    _same(cdr.thruster_cdr(thrusters, EPOCH), build.thruster_msg(thrusters, EPOCH))


@pytest.mark.parametrize('case', range(CASES))
def test_diagnostics_bytes_equal_rclpy(case):
    t = _stamp()
    diags = [Diagnostic(t, Level(int(rng.integers(0, 4))), _text(), _text(),
                        {_text(): rng.choice([_text(), float(_values(())), int(rng.integers(-9, 99))])
                         for _ in range(int(rng.integers(0, 4)))})
             for _ in range(case % 4)]      # case 0, 4, ...: an array without statuses
    _same(cdr.diagnostics_cdr(diags, t, EPOCH), build.diagnostics_msg(diags, t, EPOCH))


def test_tick_labels_of_other_lengths_keep_the_layout():
    """A thruster command stamped at 10^20 ns or later has a longer tick label: the fields after
    it realign (checked against rclpy, not assumed)."""
    for t in (0, 10**20 + 3, 10**25):
        thrusters = ThrusterCommand(t, _values(16))
        _same(cdr.thruster_cdr(thrusters, EPOCH), build.thruster_msg(thrusters, EPOCH))


def test_epoch_shifts_every_stamp_and_nothing_else():
    """`epoch_ns` (the ROS time of sim time 0) stamps each message as if its stamps were that much
    later: the thruster command's tick label included."""
    epoch = 1_798_761_600 * 10**9 + 123
    t = int(rng.integers(0, 10**13))
    later = t + epoch
    pairs = [
        (cdr.clock_cdr(t, epoch), cdr.clock_cdr(later)),
        (cdr.thruster_cdr(ThrusterCommand(t, np.ones(16)), epoch), cdr.thruster_cdr(ThrusterCommand(later, np.ones(16)))),
        (cdr.shear_cdr(None, t, epoch), cdr.shear_cdr(None, later)),
        (cdr.diagnostics_cdr([Diagnostic(t, Level.OK, 'a', 'b')], t, epoch),
         cdr.diagnostics_cdr([Diagnostic(t, Level.OK, 'a', 'b')], later)),
    ]
    state = RelativeState(t, _values(3), _values(3))
    pairs.append((cdr.relative_cdr(state, epoch), cdr.relative_cdr(RelativeState(later, state.position, state.velocity))))
    for shifted, expected in pairs:
        assert shifted == expected
