"""Dataclass → rclpy message builders: the reference the CDR encoders of
`starshade_msgs_py.cdr` (what the nodes publish) are checked against (`rclpy.serialization` of
these messages gives the same bytes, tests/ros/test_cdr.py), and the messages the node-shell tests
feed to a node's callbacks. Every conversion is exact for the fields it carries; ROS time = epoch +
sim time, as the nodes stamp it."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelStamped, AccelWithCovarianceStamped, PoseWithCovarianceStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from starshade_msgs_py.decode import NO_SAMPLE, thruster_tick_label
from starshade_msgs_py.stamps import to_ros_ns
from starshade_msgs_py.topics import FRAME_BODY, FRAME_FORMATION, FRAME_ICRF
from starshade_msgs_py.types import (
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
from starshade_ros.messages import to_time

Vec3 = np.ndarray | Sequence[float]   # an x, y, z triple


def _set_xyz(target: Any, v: Vec3) -> None:
    target.x, target.y, target.z = float(v[0]), float(v[1]), float(v[2])


def _cov6(block: np.ndarray) -> list[float]:
    """3x3 linear block into a 6x6 row-major ROS covariance; the rotational block is unused (0)."""
    c = np.zeros((6, 6))
    c[:3, :3] = block
    return [float(x) for x in c.ravel()]


# ----------------------------------------------------------------------------- clock and truth

def clock_msg(t_ns: int, epoch_ns: int) -> Clock:
    """Sim time as a `rosgraph_msgs/Clock` (ROS time)."""
    return Clock(clock=to_time(t_ns, epoch_ns))


def _odometry(t_ns: int, epoch_ns: int, frame: str, child: str, position: Vec3, velocity: Vec3) -> Odometry:
    m = Odometry()
    m.header.stamp = to_time(t_ns, epoch_ns)
    m.header.frame_id = frame
    m.child_frame_id = child
    _set_xyz(m.pose.pose.position, position)
    m.pose.pose.orientation.w = 1.0
    _set_xyz(m.twist.twist.linear, velocity)
    return m


def telescope_msg(s: TelescopeState, epoch_ns: int) -> Odometry:
    """The telescope state as `nav_msgs/Odometry` in frame icrf."""
    return _odometry(s.stamp_ns, epoch_ns, FRAME_ICRF, 'telescope', s.position, s.velocity)


def relative_msg(s: RelativeState, epoch_ns: int) -> Odometry:
    """The relative state as `nav_msgs/Odometry` in the formation frame."""
    return _odometry(s.stamp_ns, epoch_ns, FRAME_FORMATION, 'starshade', s.position, s.velocity)


def accel_msg(a: RelativeAcceleration, epoch_ns: int) -> AccelStamped:
    """The relative acceleration as `geometry_msgs/AccelStamped` in the formation frame."""
    m = AccelStamped()
    m.header.stamp = to_time(a.stamp_ns, epoch_ns)
    m.header.frame_id = FRAME_FORMATION
    _set_xyz(m.accel.linear, a.acceleration)
    return m


def attitude_msg(a: Attitude, epoch_ns: int) -> Imu:
    """Imu in frame F: orientation rotates body vectors into F; angular_velocity in the body frame
    (as an IMU on the body measures it); linear acceleration not provided (covariance[0] = −1)."""
    m = Imu()
    m.header.stamp = to_time(a.stamp_ns, epoch_ns)
    m.header.frame_id = FRAME_FORMATION
    q = a.quaternion
    m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w = (float(x) for x in q)
    m.orientation_covariance = [float(x) for x in np.asarray(a.quaternion_cov).ravel()]
    _set_xyz(m.angular_velocity, a.body_rate)
    m.angular_velocity_covariance = [float(x) for x in np.asarray(a.rate_cov).ravel()]
    m.linear_acceleration_covariance = [-1.0] + [0.0] * 8
    return m


# ----------------------------------------------------------------------------- measurements

def _pose_msg(t_ns: int, epoch_ns: int) -> PoseWithCovarianceStamped:
    """A measurement message in F stamped sim time `t_ns`, identity orientation, zero pose and covariance."""
    m = PoseWithCovarianceStamped()
    m.header.stamp = to_time(t_ns, epoch_ns)
    m.header.frame_id = FRAME_FORMATION
    m.pose.pose.orientation.w = 1.0
    return m


def _no_sample_msg(tick_ns: int, epoch_ns: int) -> PoseWithCovarianceStamped:
    m = _pose_msg(tick_ns, epoch_ns)
    cov = [0.0] * 36
    cov[0] = NO_SAMPLE
    m.pose.covariance = cov
    return m


def shear_msg(s: ShearMeasurement | None, tick_ns: int, epoch_ns: int) -> PoseWithCovarianceStamped:
    """Shear in position.x/y with its 2x2 covariance; None becomes the no-sample marker."""
    if s is None:
        return _no_sample_msg(tick_ns, epoch_ns)
    m = _pose_msg(s.stamp_ns, epoch_ns)
    m.pose.pose.position.x, m.pose.pose.position.y = float(s.shear[0]), float(s.shear[1])
    c = np.zeros((6, 6))
    c[:2, :2] = s.covariance
    m.pose.covariance = [float(x) for x in c.ravel()]
    return m


def range_msg(r: RangeMeasurement | None, tick_ns: int, epoch_ns: int) -> PoseWithCovarianceStamped:
    """Range in position.z with its variance at covariance[14]; None becomes the no-sample marker."""
    if r is None:
        return _no_sample_msg(tick_ns, epoch_ns)
    m = _pose_msg(r.stamp_ns, epoch_ns)
    m.pose.pose.position.z = float(r.range_m)
    cov = [0.0] * 36
    cov[14] = float(r.variance)
    m.pose.covariance = cov
    return m


# ----------------------------------------------------------------------------- GNC

def estimate_msgs(e: StateEstimate, epoch_ns: int) -> tuple[Odometry, AccelWithCovarianceStamped]:
    """An estimate as Odometry (position, velocity) + AccelWithCovarianceStamped, block covariances."""
    o = Odometry()
    o.header.stamp = to_time(e.stamp_ns, epoch_ns)
    o.header.frame_id = FRAME_FORMATION
    o.child_frame_id = 'starshade'
    _set_xyz(o.pose.pose.position, e.position)
    o.pose.pose.orientation.w = 1.0
    o.pose.covariance = _cov6(e.covariance[0:3, 0:3])
    _set_xyz(o.twist.twist.linear, e.velocity)
    o.twist.covariance = _cov6(e.covariance[3:6, 3:6])
    a = AccelWithCovarianceStamped()
    a.header.stamp = to_time(e.stamp_ns, epoch_ns)
    a.header.frame_id = FRAME_FORMATION
    _set_xyz(a.accel.accel.linear, e.acceleration)
    a.accel.covariance = _cov6(e.covariance[6:9, 6:9])
    return o, a


def delta_v_msg(c: DeltaVCommand, epoch_ns: int) -> Vector3Stamped:
    """A Δv command as `geometry_msgs/Vector3Stamped` in the formation frame."""
    m = Vector3Stamped()
    m.header.stamp = to_time(c.stamp_ns, epoch_ns)
    m.header.frame_id = FRAME_FORMATION
    _set_xyz(m.vector, c.delta_v)
    return m


def thruster_msg(c: ThrusterCommand, epoch_ns: int) -> Float64MultiArray:
    """16 on-times as a 1 × 16 array: dim[0] is the tick the command belongs to, its label
    `tick_ns=<20 digits>` in ROS time (Float64MultiArray has no header, and the environment must tell a late
    command of a coasted tick from the current one), dim[1] the thrusters, label 'thruster'."""
    m = Float64MultiArray()
    m.layout.dim = [MultiArrayDimension(label=thruster_tick_label(to_ros_ns(c.stamp_ns, epoch_ns)), size=1, stride=N_THRUSTERS),
                    MultiArrayDimension(label='thruster', size=N_THRUSTERS, stride=N_THRUSTERS)]
    m.data = [float(x) for x in c.on_times]
    return m


def diagnostics_msg(diags: list[Diagnostic], t_ns: int, epoch_ns: int) -> DiagnosticArray:
    """Diagnostics as one `diagnostic_msgs/DiagnosticArray` stamped sim time `t_ns`."""
    m = DiagnosticArray()
    m.header.stamp = to_time(t_ns, epoch_ns)
    m.status = [DiagnosticStatus(level=bytes([int(d.level)]), name=d.name, message=d.message,
                                 hardware_id=FRAME_BODY,
                                 values=[KeyValue(key=k, value=str(v)) for k, v in d.values.items()])
                for d in diags]
    return m

