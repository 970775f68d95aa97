"""Message → dataclass: the plain decoding logic, without ROS.

Every decoder reads attributes only, so it takes an rclpy message and one deserialised by
rosbags (the bag tools' side, which must not need rclpy) alike. The layouts are those the
builders of `starshade_ros.messages` write (docs/architecture.md, "Message contract"); every
conversion is exact for the fields it carries (float64 stays float64, times are integer ns).
Messages carry ROS time; every decoder takes `epoch_ns`, the ROS time of the scenario epoch, and
returns sim time (`stamps.to_sim_ns`): a stamp of the epoch plus 12 s decodes as 12 s.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from .stamps import header_ns, time_ns, to_sim_ns
from .topics import FRAME_FORMATION
from .types import (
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

NO_SAMPLE = -1.0   # covariance[0] of a "no new sample this tick" sensor message (REP-145 style)
TICK_LABEL = 'tick_ns='   # label prefix of a thruster command's dim[0]: the tick it belongs to

# The 3×3 diagonal blocks (position, velocity, acceleration) of a 9×9 estimate covariance.
_PUBLISHED_BLOCKS = np.kron(np.eye(3, dtype=bool), np.ones((3, 3), dtype=bool))

# Messages are duck-typed: rclpy classes on the node side, rosbags classes on the bag side.
Msg = Any


def xyz(v: Msg) -> np.ndarray:
    """A `geometry_msgs` Vector3/Point-shaped value as a float64 array (x, y, z)."""
    return np.array([v.x, v.y, v.z], dtype=float)


def from_time(t: Msg, epoch_ns: int) -> int:
    """A `builtin_interfaces/Time` (ROS time, e.g. a /clock) as sim time in integer ns."""
    return to_sim_ns(time_ns(t), epoch_ns)


def stamp_ns(m: Msg, epoch_ns: int) -> int:
    """The header stamp of a stamped message as sim time in integer ns."""
    return to_sim_ns(header_ns(m.header), epoch_ns)


def telescope_from_msg(m: Msg, epoch_ns: int) -> TelescopeState:
    """`nav_msgs/Odometry` (frame icrf) → TelescopeState."""
    return TelescopeState(stamp_ns(m, epoch_ns), xyz(m.pose.pose.position), xyz(m.twist.twist.linear))


def relative_from_msg(m: Msg, epoch_ns: int) -> RelativeState:
    """`nav_msgs/Odometry` (frame formation) → RelativeState."""
    return RelativeState(stamp_ns(m, epoch_ns), xyz(m.pose.pose.position), xyz(m.twist.twist.linear))


def accel_from_msg(m: Msg, epoch_ns: int) -> RelativeAcceleration:
    """`geometry_msgs/AccelStamped` → RelativeAcceleration."""
    return RelativeAcceleration(stamp_ns(m, epoch_ns), xyz(m.accel.linear))


def attitude_from_msg(m: Msg, epoch_ns: int) -> Attitude:
    """`sensor_msgs/Imu` → Attitude (orientation B→F, body rates, their covariances)."""
    o = m.orientation
    return Attitude(stamp_ns(m, epoch_ns), np.array([o.x, o.y, o.z, o.w], dtype=float),
                    xyz(m.angular_velocity), np.array(m.orientation_covariance, dtype=float).reshape(3, 3),
                    np.array(m.angular_velocity_covariance, dtype=float).reshape(3, 3))


def is_no_sample(m: Msg) -> bool:
    """Whether a `PoseWithCovarianceStamped` sensor message is the "no sample this tick" marker."""
    return bool(m.pose.covariance[0] == NO_SAMPLE)


def measurement_frame_ok(m: Msg) -> bool:
    """Whether a sensor message is in the formation frame (the only frame the estimator takes)."""
    return bool(m.header.frame_id == FRAME_FORMATION)


def shear_from_msg(m: Msg, epoch_ns: int) -> ShearMeasurement | None:
    """Shear in position.x/y with its 2x2 covariance; None for the no-sample marker."""
    if is_no_sample(m):
        return None
    c = np.array(m.pose.covariance, dtype=float).reshape(6, 6)
    p = m.pose.pose.position
    return ShearMeasurement(stamp_ns(m, epoch_ns), np.array([p.x, p.y], dtype=float), c[:2, :2].copy())


def range_from_msg(m: Msg, epoch_ns: int) -> RangeMeasurement | None:
    """Range in position.z with its variance at covariance[14]; None for the no-sample marker."""
    if is_no_sample(m):
        return None
    return RangeMeasurement(stamp_ns(m, epoch_ns), float(m.pose.pose.position.z), float(m.pose.covariance[14]))


def published_estimate(e: StateEstimate, share_vectors: bool = False) -> StateEstimate:
    """What a consumer of /gnc/estimate + /gnc/accel_estimate can know of an estimate.

    Odometry and AccelWithCovariance carry the position, velocity and acceleration covariance
    blocks but not their cross-covariances. The in-process loop hands consumers this view, so
    both modes agree.

    Parameters
    ----------
    e : StateEstimate
        The estimate as the estimator made it.
    share_vectors : bool
        Reuse `e`'s position, velocity and acceleration arrays instead of copying them, for a
        caller that drops `e` (the in-process loop); the covariance is always a new array.

    Returns
    -------
    StateEstimate
        The estimate with the cross-covariances between the blocks zeroed.
    """
    c = np.where(_PUBLISHED_BLOCKS, e.covariance, 0.0)
    if share_vectors:
        return StateEstimate(e.stamp_ns, e.position, e.velocity, e.acceleration, c)
    return StateEstimate(e.stamp_ns, e.position.copy(), e.velocity.copy(), e.acceleration.copy(), c)


def estimate_from_msgs(o: Msg, a: Msg | None, epoch_ns: int) -> StateEstimate:
    """`nav_msgs/Odometry` + `AccelWithCovarianceStamped` → StateEstimate.

    The 9x9 covariance is block-diagonal: the 3x3 top-left blocks of the messages' 6x6 row-major
    (x, y, z, rotx, roty, rotz) covariances. Without the acceleration message (a bag that lacks
    it) the acceleration and its block are zero.
    """
    c = np.zeros((9, 9))
    c[0:3, 0:3] = np.array(o.pose.covariance, dtype=float).reshape(6, 6)[:3, :3]
    c[3:6, 3:6] = np.array(o.twist.covariance, dtype=float).reshape(6, 6)[:3, :3]
    if a is not None:
        c[6:9, 6:9] = np.array(a.accel.covariance, dtype=float).reshape(6, 6)[:3, :3]
    acceleration = xyz(a.accel.accel.linear) if a is not None else np.zeros(3)
    return StateEstimate(stamp_ns(o, epoch_ns), xyz(o.pose.pose.position), xyz(o.twist.twist.linear),
                         acceleration, c)


def delta_v_from_msg(m: Msg, epoch_ns: int) -> DeltaVCommand:
    """`geometry_msgs/Vector3Stamped` → DeltaVCommand."""
    return DeltaVCommand(stamp_ns(m, epoch_ns), xyz(m.vector))


def thruster_tick_label(ros_ns: int) -> str:
    """The dim[0] label of a thruster command stamped `ros_ns` (ROS time, like every stamp on
    the wire): `tick_ns=<20 digits>`."""
    return f'{TICK_LABEL}{int(ros_ns):020d}'


def thruster_from_msg(m: Msg, tick_ns: int, epoch_ns: int) -> ThrusterCommand:
    """The command with the tick its layout names, in sim time.

    A message without one (another publisher's) is taken for `tick_ns` (sim time), the tick the
    receiver is at. The array is returned as sent (any length); validating it is the consumer's job.
    """
    stamp = int(tick_ns)
    dims = m.layout.dim
    if dims and dims[0].label.startswith(TICK_LABEL) and dims[0].label[len(TICK_LABEL):].isdigit():
        stamp = to_sim_ns(int(dims[0].label[len(TICK_LABEL):]), epoch_ns)
    return ThrusterCommand(stamp, np.array(m.data, dtype=float))


def diagnostic_level(raw: Any) -> Level:
    """A `DiagnosticStatus.level` (a byte in rclpy, an int in rosbags) as a Level."""
    return Level(raw[0] if isinstance(raw, (bytes, bytearray)) else int(raw))


def diagnostics_from_msg(m: Msg, epoch_ns: int) -> list[Diagnostic]:
    """`diagnostic_msgs/DiagnosticArray` → one Diagnostic per status."""
    stamp = stamp_ns(m, epoch_ns)
    return [Diagnostic(stamp, diagnostic_level(s.level), s.name, s.message, {kv.key: kv.value for kv in s.values})
            for s in m.status]
