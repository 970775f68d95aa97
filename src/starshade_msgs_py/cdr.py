"""The contract's messages straight to CDR bytes, without building ROS message objects.

Every node publishes these bytes (`Publisher.publish(bytes)`: rmw sends them as they are), and the
in-process loop's bag holds them. Building an rclpy message object and having rclpy serialise it
cost ~100 µs per message in the in-process bag, and a large part of a DDS tick. The functions here
write the bytes rclpy's serializer writes for the equivalent rclpy message (`clock_cdr(t_ns)` ≡
`serialize_message(Clock(clock=...))`, and so on for every topic; `tests/ros/test_cdr.py` compares
them over random inputs against the reference builders of `tests/helpers/rclpy_messages.py`),
stamps taken from the dataclasses, `epoch_ns` added to each (the ROS time of sim time 0, 0 for
stamps in sim time). So a DDS bag and an in-process bag of one seed hold the same bytes. One
difference from rclpy: rmw leaves alignment padding unwritten (whatever its buffer held), these
functions write zeros.

The encoding is the one rmw writes for ROS 2: the 4-byte encapsulation header `00 01 00 00`
(plain CDR, little-endian), then the fields in declaration order, every primitive aligned to its
own size counted from the end of that header; a string is a uint32 length (with its NUL), the
UTF-8 bytes and the NUL; a sequence a uint32 count, then its elements; a fixed array its elements
alone. The topics' frame ids are constants, so every message but the diagnostics has a fixed
layout: a precompiled `struct.Struct` whose always-zero fields are pad bytes (`x`: +0.0).

It lives in the vocabulary, beside `decode` (message → dataclass; this is dataclass → bytes): it
needs no ROS, so an in-process run writes its bag without importing rclpy.
"""
from __future__ import annotations

import struct
from collections.abc import Sequence
from functools import lru_cache

import numpy as np

from .decode import NO_SAMPLE, thruster_tick_label
from .stamps import split_ns, to_ros_ns
from .topics import FRAME_BODY, FRAME_FORMATION, FRAME_ICRF
from .types import (
    N_THRUSTERS,
    Attitude,
    DeltaVCommand,
    Diagnostic,
    RangeMeasurement,
    RelativeAcceleration,
    RelativeState,
    ShearMeasurement,
    StateEstimate,
    TelescopeState,
    ThrusterCommand,
)

__all__ = [
    'ENCAPSULATION', 'accel_cdr', 'attitude_cdr', 'clock_cdr', 'delta_v_cdr', 'diagnostics_cdr', 'estimate_cdrs',
    'range_cdr', 'relative_cdr', 'shear_cdr', 'telescope_cdr', 'thruster_cdr',
]

ENCAPSULATION = b'\x00\x01\x00\x00'     # CDR_LE: plain CDR, little-endian, no options


def cdr_string(text: str) -> bytes:
    """A CDR string: uint32 byte length including the NUL, the UTF-8 bytes, the NUL."""
    data = text.encode()
    return struct.pack('<I', len(data) + 1) + data + b'\0'


class _Layout:
    """A fixed CDR layout laid out field by field into one `struct` format: every field is
    aligned to its size relative to the end of the encapsulation header (the first field of the
    format, a 4-byte argument)."""

    def __init__(self) -> None:
        self._format = ['<4s']
        self._offset = 0        # bytes after the encapsulation header

    def _align(self, size: int) -> None:
        pad = -self._offset % size
        if pad:
            self._format.append(f'{pad}x')
            self._offset += pad

    def values(self, code: str, count: int = 1) -> _Layout:
        """`count` primitives of struct type `code`, each an argument of `pack`."""
        size = struct.calcsize('<' + code)
        self._align(size)
        self._format.append(f'{count}{code}')
        self._offset += size * count
        return self

    def zeros(self, code: str, count: int) -> _Layout:
        """`count` primitives of type `code` that are always 0 (padding bytes: no argument)."""
        size = struct.calcsize('<' + code)
        self._align(size)
        self._format.append(f'{size * count}x')
        self._offset += size * count
        return self

    def string(self, text: str) -> _Layout:
        """A string of `text`'s byte length, one argument: `cdr_string(text)` or another of that length."""
        self._align(4)
        n = len(cdr_string(text))
        self._format.append(f'{n}s')
        self._offset += n
        return self

    def stamped(self, frame: str) -> _Layout:
        """A std_msgs/Header: stamp sec, nanosec (two arguments), then `frame` (one argument)."""
        return self.values('i').values('I').string(frame)

    def covariance_3x3_in_6x6(self) -> _Layout:
        """float64[36] holding a 3x3 block top-left (three rows of 3 arguments), zeros elsewhere."""
        for _ in range(3):
            self.values('d', 3).zeros('d', 3)
        return self.zeros('d', 18)

    def compile(self) -> struct.Struct:
        """The finished layout."""
        return struct.Struct(''.join(self._format))


Vec = Sequence[float] | np.ndarray

_F = cdr_string(FRAME_FORMATION)
_ICRF = cdr_string(FRAME_ICRF)
_STARSHADE = cdr_string('starshade')
_TELESCOPE = cdr_string('telescope')
_BODY = cdr_string(FRAME_BODY)
_EMPTY = cdr_string('')

_CLOCK = _Layout().values('i').values('I').compile()


def _odometry_layout(frame: str, child: str, covariances: bool) -> struct.Struct:
    """nav_msgs/Odometry: header, child, position, orientation x y z (0) w, pose covariance,
    linear velocity, angular velocity (0), twist covariance; covariances 3x3 blocks or all zero."""
    layout = _Layout().stamped(frame).string(child).values('d', 3).zeros('d', 3).values('d')
    layout = layout.covariance_3x3_in_6x6() if covariances else layout.zeros('d', 36)
    layout.values('d', 3).zeros('d', 3)
    return (layout.covariance_3x3_in_6x6() if covariances else layout.zeros('d', 36)).compile()


_TRUTH_ODOMETRY_ICRF = _odometry_layout(FRAME_ICRF, 'telescope', False)
_TRUTH_ODOMETRY_F = _odometry_layout(FRAME_FORMATION, 'starshade', False)
_ESTIMATE_ODOMETRY = _odometry_layout(FRAME_FORMATION, 'starshade', True)
# geometry_msgs/AccelStamped: header, linear, angular (0).
_ACCEL_STAMPED = _Layout().stamped(FRAME_FORMATION).values('d', 3).zeros('d', 3).compile()
# geometry_msgs/AccelWithCovarianceStamped: header, linear, angular (0), covariance.
_ACCEL_WITH_COVARIANCE = (_Layout().stamped(FRAME_FORMATION).values('d', 3).zeros('d', 3)
                          .covariance_3x3_in_6x6().compile())
# sensor_msgs/Imu: header, orientation, its covariance, angular velocity, its covariance, linear
# acceleration (0) and its covariance (-1, then zeros: not provided).
_IMU = (_Layout().stamped(FRAME_FORMATION).values('d', 4).values('d', 9).values('d', 3).values('d', 9)
        .zeros('d', 3).values('d').zeros('d', 8).compile())


def _pose_with_covariance_stamped() -> _Layout:
    """geometry_msgs/PoseWithCovarianceStamped up to its covariance: header, position, orientation
    x y z (0) w."""
    return _Layout().stamped(FRAME_FORMATION).values('d', 3).zeros('d', 3).values('d')


# The measurements' covariances: shear at [0, 1, 6, 7], range at [14], no-sample marker at [0].
_SHEAR = _pose_with_covariance_stamped().values('d', 2).zeros('d', 4).values('d', 2).zeros('d', 28).compile()
_RANGE = _pose_with_covariance_stamped().zeros('d', 14).values('d').zeros('d', 21).compile()
_NO_SAMPLE = _pose_with_covariance_stamped().values('d').zeros('d', 35).compile()
# geometry_msgs/Vector3Stamped: header, vector.
_VECTOR3_STAMPED = _Layout().stamped(FRAME_FORMATION).values('d', 3).compile()


@lru_cache(maxsize=4)
def _thruster_layout(label_bytes: int, n: int) -> struct.Struct:
    """std_msgs/Float64MultiArray with two dimensions, the first labelled with `label_bytes`
    bytes, the second 'thruster': dim count, dims (label, size, stride), data_offset, n data."""
    return (_Layout().values('I').string('x' * label_bytes).values('I', 2).string('thruster').values('I', 2)
            .values('I').values('I').values('d', n).compile())


_THRUSTER_LABEL = cdr_string('thruster')
_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')


def _ros_stamp(t_ns: int, epoch_ns: int) -> tuple[int, int]:
    """(`sec`, `nanosec`) of the ROS time of sim time `t_ns`."""
    return split_ns(to_ros_ns(t_ns, epoch_ns))


def clock_cdr(t_ns: int, epoch_ns: int = 0) -> bytes:
    """`rosgraph_msgs/Clock` of sim time `t_ns` (ROS time)."""
    return _CLOCK.pack(ENCAPSULATION, *_ros_stamp(t_ns, epoch_ns))


def telescope_cdr(s: TelescopeState, epoch_ns: int = 0) -> bytes:
    """`nav_msgs/Odometry` of the telescope state in frame icrf, child frame telescope."""
    p, v = s.position, s.velocity
    return _TRUTH_ODOMETRY_ICRF.pack(ENCAPSULATION, *_ros_stamp(s.stamp_ns, epoch_ns), _ICRF, _TELESCOPE,
                                     p[0], p[1], p[2], 1.0, v[0], v[1], v[2])


def relative_cdr(s: RelativeState, epoch_ns: int = 0) -> bytes:
    """`nav_msgs/Odometry` of the relative state in the formation frame, child frame starshade."""
    p, v = s.position, s.velocity
    return _TRUTH_ODOMETRY_F.pack(ENCAPSULATION, *_ros_stamp(s.stamp_ns, epoch_ns), _F, _STARSHADE,
                                  p[0], p[1], p[2], 1.0, v[0], v[1], v[2])


def accel_cdr(a: RelativeAcceleration, epoch_ns: int = 0) -> bytes:
    """`geometry_msgs/AccelStamped` of the relative acceleration in the formation frame."""
    x = a.acceleration
    return _ACCEL_STAMPED.pack(ENCAPSULATION, *_ros_stamp(a.stamp_ns, epoch_ns), _F, x[0], x[1], x[2])


def attitude_cdr(a: Attitude, epoch_ns: int = 0) -> bytes:
    """`sensor_msgs/Imu` of an attitude in frame F: the orientation rotates body vectors into F, the
    angular velocity is in the body frame (as an IMU on the body measures it), no linear
    acceleration (its covariance[0] = −1)."""
    q, w = a.quaternion, a.body_rate
    return _IMU.pack(ENCAPSULATION, *_ros_stamp(a.stamp_ns, epoch_ns), _F, q[0], q[1], q[2], q[3],
                     *np.asarray(a.quaternion_cov).ravel().tolist(), w[0], w[1], w[2],
                     *np.asarray(a.rate_cov).ravel().tolist(), -1.0)


def shear_cdr(s: ShearMeasurement | None, tick_ns: int, epoch_ns: int = 0) -> bytes:
    """`geometry_msgs/PoseWithCovarianceStamped` of a shear sample (position.x/y, its 2×2
    covariance in the 6×6's linear block), or the no-sample marker stamped `tick_ns`."""
    if s is None:
        return _no_sample_cdr(tick_ns, epoch_ns)
    c = s.covariance
    return _SHEAR.pack(ENCAPSULATION, *_ros_stamp(s.stamp_ns, epoch_ns), _F, s.shear[0], s.shear[1], 0.0, 1.0,
                       c[0][0], c[0][1], c[1][0], c[1][1])


def range_cdr(r: RangeMeasurement | None, tick_ns: int, epoch_ns: int = 0) -> bytes:
    """`geometry_msgs/PoseWithCovarianceStamped` of a range sample (position.z, its variance at
    covariance[14]), or the no-sample marker stamped `tick_ns`."""
    if r is None:
        return _no_sample_cdr(tick_ns, epoch_ns)
    return _RANGE.pack(ENCAPSULATION, *_ros_stamp(r.stamp_ns, epoch_ns), _F, 0.0, 0.0, r.range_m, 1.0, r.variance)


def _no_sample_cdr(tick_ns: int, epoch_ns: int) -> bytes:
    return _NO_SAMPLE.pack(ENCAPSULATION, *_ros_stamp(tick_ns, epoch_ns), _F, 0.0, 0.0, 0.0, 1.0, NO_SAMPLE)


def estimate_cdrs(e: StateEstimate, epoch_ns: int = 0) -> tuple[bytes, bytes]:
    """`nav_msgs/Odometry` (position, velocity) and `geometry_msgs/AccelWithCovarianceStamped`
    of an estimate, with the 3×3 diagonal blocks of its covariance."""
    sec, nanosec = _ros_stamp(e.stamp_ns, epoch_ns)
    c = np.asarray(e.covariance).tolist()      # one conversion; the rows' blocks are list slices
    p, v, a = e.position, e.velocity, e.acceleration
    odometry = _ESTIMATE_ODOMETRY.pack(ENCAPSULATION, sec, nanosec, _F, _STARSHADE, p[0], p[1], p[2], 1.0,
                                       *c[0][0:3], *c[1][0:3], *c[2][0:3], v[0], v[1], v[2],
                                       *c[3][3:6], *c[4][3:6], *c[5][3:6])
    accel = _ACCEL_WITH_COVARIANCE.pack(ENCAPSULATION, sec, nanosec, _F, a[0], a[1], a[2],
                                        *c[6][6:9], *c[7][6:9], *c[8][6:9])
    return odometry, accel


def delta_v_cdr(c: DeltaVCommand, epoch_ns: int = 0) -> bytes:
    """`geometry_msgs/Vector3Stamped` of a Δv command in the formation frame."""
    d = c.delta_v
    return _VECTOR3_STAMPED.pack(ENCAPSULATION, *_ros_stamp(c.stamp_ns, epoch_ns), _F, d[0], d[1], d[2])


def thruster_cdr(c: ThrusterCommand, epoch_ns: int = 0) -> bytes:
    """`std_msgs/Float64MultiArray` of a thruster command: its 16 on-times as 1 × 16, dim[0]
    labelled with the tick the command belongs to, dim[1] 'thruster'."""
    label = thruster_tick_label(to_ros_ns(c.stamp_ns, epoch_ns)).encode()
    on_times = np.asarray(c.on_times).tolist()
    layout = _thruster_layout(len(label), len(on_times))
    return layout.pack(ENCAPSULATION, 2, _U32.pack(len(label) + 1) + label + b'\0', 1, N_THRUSTERS, _THRUSTER_LABEL,
                       N_THRUSTERS, N_THRUSTERS, 0, len(on_times), *on_times)


def diagnostics_cdr(diags: list[Diagnostic], stamp_ns: int, epoch_ns: int = 0) -> bytes:
    """`diagnostic_msgs/DiagnosticArray` of diagnostics stamped `stamp_ns`.
    Variable layout: written field by field, aligning each uint32 to 4."""
    out = bytearray(ENCAPSULATION)
    out += _STAMP.pack(*_ros_stamp(stamp_ns, epoch_ns))
    out += _EMPTY               # header.frame_id
    _put_u32(out, len(diags))
    for d in diags:
        out.append(int(d.level))
        _put_string(out, d.name)
        _put_string(out, d.message)
        _align4(out)
        out += _BODY            # hardware_id
        _put_u32(out, len(d.values))
        for key, value in d.values.items():
            _put_string(out, key)
            _put_string(out, str(value))
    return bytes(out)


def _align4(out: bytearray) -> None:
    pad = -(len(out) - len(ENCAPSULATION)) % 4
    if pad:
        out += bytes(pad)


def _put_u32(out: bytearray, value: int) -> None:
    _align4(out)
    out += _U32.pack(value)


def _put_string(out: bytearray, text: str) -> None:
    _align4(out)
    out += cdr_string(text)
