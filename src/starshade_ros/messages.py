"""Dataclass ⇄ ROS message conversions: the only module that knows message classes.

Every conversion is exact for the fields it carries (float64 stays float64, times are integer ns),
so a core fed through messages sees the same numbers as a core fed directly — except where a
standard message cannot carry something, which `published_estimate` makes explicit.
"""
from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import (AccelStamped, AccelWithCovarianceStamped, PoseWithCovarianceStamped,
                               Vector3Stamped)
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from starshade_msgs_py.topics import FRAME_BODY, FRAME_FORMATION, FRAME_ICRF
from starshade_msgs_py.types import (N_THRUSTERS, NS_PER_S, Attitude, DeltaVCommand, Diagnostic, Level,
                    RangeMeasurement, RelativeAcceleration, RelativeState, ShearMeasurement,
                    StateEstimate, TelescopeState, ThrusterCommand)

NO_SAMPLE = -1.0   # covariance[0] of a "no new sample this tick" sensor message (REP-145 style)


def to_time(t_ns: int) -> Time:
    sec, nsec = divmod(int(t_ns), NS_PER_S)
    return Time(sec=sec, nanosec=nsec)


def from_time(t: Time) -> int:
    return int(t.sec) * NS_PER_S + int(t.nanosec)


def _xyz(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=float)


def _set_xyz(target, v) -> None:
    target.x, target.y, target.z = float(v[0]), float(v[1]), float(v[2])


def _cov6(block: np.ndarray) -> list[float]:
    """3x3 linear block into a 6x6 row-major ROS covariance; the rotational block is unused (0)."""
    c = np.zeros((6, 6))
    c[:3, :3] = block
    return [float(x) for x in c.ravel()]


# ----------------------------------------------------------------------------- clock and truth

def clock_msg(t_ns: int) -> Clock:
    return Clock(clock=to_time(t_ns))


def _odometry(stamp_ns: int, frame: str, child: str, position, velocity) -> Odometry:
    m = Odometry()
    m.header.stamp = to_time(stamp_ns)
    m.header.frame_id = frame
    m.child_frame_id = child
    _set_xyz(m.pose.pose.position, position)
    m.pose.pose.orientation.w = 1.0
    _set_xyz(m.twist.twist.linear, velocity)
    return m


def telescope_msg(s: TelescopeState) -> Odometry:
    return _odometry(s.stamp_ns, FRAME_ICRF, 'telescope', s.position, s.velocity)


def telescope_from_msg(m: Odometry) -> TelescopeState:
    return TelescopeState(from_time(m.header.stamp), _xyz(m.pose.pose.position), _xyz(m.twist.twist.linear))


def relative_msg(s: RelativeState) -> Odometry:
    return _odometry(s.stamp_ns, FRAME_FORMATION, 'starshade', s.position, s.velocity)


def relative_from_msg(m: Odometry) -> RelativeState:
    return RelativeState(from_time(m.header.stamp), _xyz(m.pose.pose.position), _xyz(m.twist.twist.linear))


def accel_msg(a: RelativeAcceleration) -> AccelStamped:
    m = AccelStamped()
    m.header.stamp = to_time(a.stamp_ns)
    m.header.frame_id = FRAME_FORMATION
    _set_xyz(m.accel.linear, a.acceleration)
    return m


def accel_from_msg(m: AccelStamped) -> RelativeAcceleration:
    return RelativeAcceleration(from_time(m.header.stamp), _xyz(m.accel.linear))


def attitude_msg(a: Attitude) -> Imu:
    """Imu in frame F: orientation rotates body vectors into F; angular_velocity in the body frame
    (as an IMU on the body measures it); linear acceleration not provided (covariance[0] = −1)."""
    m = Imu()
    m.header.stamp = to_time(a.stamp_ns)
    m.header.frame_id = FRAME_FORMATION
    q = a.quaternion
    m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w = (float(x) for x in q)
    m.orientation_covariance = [float(x) for x in np.asarray(a.quaternion_cov).ravel()]
    _set_xyz(m.angular_velocity, a.body_rate)
    m.angular_velocity_covariance = [float(x) for x in np.asarray(a.rate_cov).ravel()]
    m.linear_acceleration_covariance = [-1.0] + [0.0] * 8
    return m


def attitude_from_msg(m: Imu) -> Attitude:
    o = m.orientation
    return Attitude(from_time(m.header.stamp), np.array([o.x, o.y, o.z, o.w], dtype=float),
                    _xyz(m.angular_velocity), np.array(m.orientation_covariance, dtype=float).reshape(3, 3),
                    np.array(m.angular_velocity_covariance, dtype=float).reshape(3, 3))


# ----------------------------------------------------------------------------- measurements

def _no_sample_msg(tick_ns: int) -> PoseWithCovarianceStamped:
    m = PoseWithCovarianceStamped()
    m.header.stamp = to_time(tick_ns)
    m.header.frame_id = FRAME_FORMATION
    m.pose.pose.orientation.w = 1.0
    cov = [0.0] * 36
    cov[0] = NO_SAMPLE
    m.pose.covariance = cov
    return m


def is_no_sample(m: PoseWithCovarianceStamped) -> bool:
    return m.pose.covariance[0] == NO_SAMPLE


def shear_msg(s: ShearMeasurement | None, tick_ns: int) -> PoseWithCovarianceStamped:
    """Shear in position.x/y with its 2x2 covariance; None becomes the no-sample marker."""
    if s is None:
        return _no_sample_msg(tick_ns)
    m = PoseWithCovarianceStamped()
    m.header.stamp = to_time(s.stamp_ns)
    m.header.frame_id = FRAME_FORMATION
    m.pose.pose.position.x, m.pose.pose.position.y = float(s.shear[0]), float(s.shear[1])
    m.pose.pose.orientation.w = 1.0
    c = np.zeros((6, 6))
    c[:2, :2] = s.covariance
    m.pose.covariance = [float(x) for x in c.ravel()]
    return m


def shear_from_msg(m: PoseWithCovarianceStamped) -> ShearMeasurement | None:
    if is_no_sample(m):
        return None
    c = np.array(m.pose.covariance, dtype=float).reshape(6, 6)
    p = m.pose.pose.position
    return ShearMeasurement(from_time(m.header.stamp), np.array([p.x, p.y], dtype=float), c[:2, :2].copy())


def range_msg(r: RangeMeasurement | None, tick_ns: int) -> PoseWithCovarianceStamped:
    """Range in position.z with its variance at covariance[14]; None becomes the no-sample marker."""
    if r is None:
        return _no_sample_msg(tick_ns)
    m = PoseWithCovarianceStamped()
    m.header.stamp = to_time(r.stamp_ns)
    m.header.frame_id = FRAME_FORMATION
    m.pose.pose.position.z = float(r.range_m)
    m.pose.pose.orientation.w = 1.0
    cov = [0.0] * 36
    cov[14] = float(r.variance)
    m.pose.covariance = cov
    return m


def range_from_msg(m: PoseWithCovarianceStamped) -> RangeMeasurement | None:
    if is_no_sample(m):
        return None
    return RangeMeasurement(from_time(m.header.stamp), float(m.pose.pose.position.z), float(m.pose.covariance[14]))


def measurement_frame_ok(m: PoseWithCovarianceStamped) -> bool:
    return m.header.frame_id == FRAME_FORMATION


# ----------------------------------------------------------------------------- GNC

def published_estimate(e: StateEstimate) -> StateEstimate:
    """What a consumer of /gnc/estimate + /gnc/accel_estimate can know: Odometry and
    AccelWithCovariance carry the position, velocity and acceleration covariance blocks but not
    their cross-covariances. The in-process loop hands consumers this view, so both modes agree."""
    c = np.zeros((9, 9))
    for i in range(3):
        c[3 * i:3 * i + 3, 3 * i:3 * i + 3] = e.covariance[3 * i:3 * i + 3, 3 * i:3 * i + 3]
    return StateEstimate(e.stamp_ns, e.position.copy(), e.velocity.copy(), e.acceleration.copy(), c)


def estimate_msgs(e: StateEstimate) -> tuple[Odometry, AccelWithCovarianceStamped]:
    o = Odometry()
    o.header.stamp = to_time(e.stamp_ns)
    o.header.frame_id = FRAME_FORMATION
    o.child_frame_id = 'starshade'
    _set_xyz(o.pose.pose.position, e.position)
    o.pose.pose.orientation.w = 1.0
    o.pose.covariance = _cov6(e.covariance[0:3, 0:3])
    _set_xyz(o.twist.twist.linear, e.velocity)
    o.twist.covariance = _cov6(e.covariance[3:6, 3:6])
    a = AccelWithCovarianceStamped()
    a.header.stamp = to_time(e.stamp_ns)
    a.header.frame_id = FRAME_FORMATION
    _set_xyz(a.accel.accel.linear, e.acceleration)
    a.accel.covariance = _cov6(e.covariance[6:9, 6:9])
    return o, a


def estimate_from_msgs(o: Odometry, a: AccelWithCovarianceStamped) -> StateEstimate:
    c = np.zeros((9, 9))
    c[0:3, 0:3] = np.array(o.pose.covariance, dtype=float).reshape(6, 6)[:3, :3]
    c[3:6, 3:6] = np.array(o.twist.covariance, dtype=float).reshape(6, 6)[:3, :3]
    c[6:9, 6:9] = np.array(a.accel.covariance, dtype=float).reshape(6, 6)[:3, :3]
    return StateEstimate(from_time(o.header.stamp), _xyz(o.pose.pose.position), _xyz(o.twist.twist.linear),
                         _xyz(a.accel.accel.linear), c)


def delta_v_msg(c: DeltaVCommand) -> Vector3Stamped:
    m = Vector3Stamped()
    m.header.stamp = to_time(c.stamp_ns)
    m.header.frame_id = FRAME_FORMATION
    _set_xyz(m.vector, c.delta_v)
    return m


def delta_v_from_msg(m: Vector3Stamped) -> DeltaVCommand:
    return DeltaVCommand(from_time(m.header.stamp), _xyz(m.vector))


TICK_LABEL = 'tick_ns='


def thruster_msg(c: ThrusterCommand) -> Float64MultiArray:
    """16 on-times as a 1 × 16 array: dim[0] is the tick the command belongs to, its label
    `tick_ns=<20 digits>` (Float64MultiArray has no header, and the environment must tell a late
    command of a coasted tick from the current one), dim[1] the thrusters, label 'thruster'."""
    m = Float64MultiArray()
    m.layout.dim = [MultiArrayDimension(label=f'{TICK_LABEL}{int(c.stamp_ns):020d}', size=1, stride=N_THRUSTERS),
                    MultiArrayDimension(label='thruster', size=N_THRUSTERS, stride=N_THRUSTERS)]
    m.data = [float(x) for x in c.on_times]
    return m


def thruster_from_msg(m: Float64MultiArray, tick_ns: int) -> ThrusterCommand:
    """The command with the tick its layout names; a message without one (another publisher's)
    is taken for `tick_ns`, the tick the receiver is at. The array is returned as sent (any
    length); validating it is the consumer's job."""
    stamp = int(tick_ns)
    dims = m.layout.dim
    if dims and dims[0].label.startswith(TICK_LABEL) and dims[0].label[len(TICK_LABEL):].isdigit():
        stamp = int(dims[0].label[len(TICK_LABEL):])
    return ThrusterCommand(stamp, np.array(m.data, dtype=float))


def diagnostics_msg(diags: list[Diagnostic], stamp_ns: int) -> DiagnosticArray:
    m = DiagnosticArray()
    m.header.stamp = to_time(stamp_ns)
    m.status = [DiagnosticStatus(level=bytes([int(d.level)]), name=d.name, message=d.message,
                                 hardware_id=FRAME_BODY,
                                 values=[KeyValue(key=k, value=str(v)) for k, v in d.values.items()])
                for d in diags]
    return m


def diagnostics_from_msg(m: DiagnosticArray) -> list[Diagnostic]:
    stamp = from_time(m.header.stamp)
    out = []
    for s in m.status:
        level = s.level[0] if isinstance(s.level, (bytes, bytearray)) else int(s.level)
        out.append(Diagnostic(stamp, Level(level), s.name, s.message, {kv.key: kv.value for kv in s.values}))
    return out
