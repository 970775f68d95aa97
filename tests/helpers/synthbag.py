"""Synthetic formation runs written as rosbag2 bags, for testing the bag tools.

`simulate()` flies a simple truth-driven disk deadband (constant-ish lateral acceleration, burns
at the 0.7 m inner threshold on the acceleration side, corrections at 0.9 m, a sideways
perturbation every few burns so that corrections really happen) and returns every array it
will write; `write_bag()` serialises them on the project's topic contract. Tests compute their
expectations from the returned arrays, independently of the analysis code.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
NS = 1_000_000_000
DISTANCE_M = 38.8e6
MASS_KG = 1300.0
THRUST_N = 22.0
ISP_G0 = 220.0 * 9.80665

TOPIC_TYPES = {
    '/clock': 'rosgraph_msgs/msg/Clock',
    '/truth/telescope': 'nav_msgs/msg/Odometry',
    '/truth/relative': 'nav_msgs/msg/Odometry',
    '/truth/relative_accel': 'geometry_msgs/msg/AccelStamped',
    '/truth/attitude': 'sensor_msgs/msg/Imu',
    '/sensors/shear': 'geometry_msgs/msg/PoseWithCovarianceStamped',
    '/sensors/range': 'geometry_msgs/msg/PoseWithCovarianceStamped',
    '/sensors/attitude': 'sensor_msgs/msg/Imu',
    '/gnc/estimate': 'nav_msgs/msg/Odometry',
    '/gnc/accel_estimate': 'geometry_msgs/msg/AccelWithCovarianceStamped',
    '/gnc/delta_v_cmd': 'geometry_msgs/msg/Vector3Stamped',
    '/gnc/thruster_cmd': 'std_msgs/msg/Float64MultiArray',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}


@dataclass
class Burn:
    k: int                  # commanding tick
    reason: str             # 'inner' | 'outer'
    dv: np.ndarray          # commanded (3,)
    dv_real: np.ndarray     # executed (3,), at tick k + 1
    propellant_kg: float


@dataclass
class SynthRun:
    t_ns: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    est_pos: np.ndarray
    est_vel: np.ndarray
    est_acc: np.ndarray
    sig_pos: np.ndarray     # 1σ per axis (constant)
    sig_vel: np.ndarray
    sig_acc: np.ndarray
    thruster: np.ndarray    # (N, 16)
    burns: list[Burn]
    rejected: list[tuple[int, str, str]] = field(default_factory=list)   # (k, topic, reason)
    faults: list[tuple[int, int, str, str]] = field(default_factory=list)  # (k, level, name, message)
    distance_m: float = DISTANCE_M
    radius_m: float = 0.7
    no_sample_ticks: tuple[int, ...] = ()
    # ROS time of sim time 0: the stamps and log times written are epoch_ns + t_ns, as a run's are;
    # 0 writes sim-time stamps and no epoch, as bags from before the epoch was recorded.
    epoch_ns: int = 0


def simulate(n_ticks: int, *, controller: bool = True, accel: float = 15e-6, z_offset: float = 1000.0,
             z_rate: float = 0.05, r_inner: float = 0.7, r_outer: float = 0.9, perturb_every: int = 4,
             start: tuple[float, float] = (0.2, -0.1)) -> SynthRun:
    """Fly `n_ticks` 1 Hz ticks. With controller=False nothing fires (the lateral requirement is
    violated for a long enough run)."""
    n = n_ticks
    t = np.arange(n, dtype=float)
    theta = 0.4 + 0.3 * np.sin(2 * np.pi * t / 20000.0)
    mag = accel * (1.0 + 0.1 * np.sin(2 * np.pi * t / 3000.0))
    acc = np.stack([mag * np.cos(theta), mag * np.sin(theta), np.full(n, 2e-7)], axis=1)
    pos = np.zeros((n, 3))
    vel = np.zeros((n, 3))
    p = np.array([start[0], start[1], DISTANCE_M + z_offset])
    v = np.array([0.0, 0.0, z_rate])
    thruster = np.zeros((n, 16))
    burns: list[Burn] = []
    pending = None
    for k in range(n):
        if pending is not None:          # the burn commanded at k-1 acts at t_k
            v = v + pending.dv_real
            pending = None
        pos[k], vel[k] = p, v
        r = np.hypot(p[0], p[1])
        rdot = (p[0] * v[0] + p[1] * v[1]) / max(r, 1e-12)
        ahat = acc[k, :2] / np.linalg.norm(acc[k, :2])
        reason = None
        if controller and rdot > 0 and r >= r_outer:
            reason = 'outer'
        elif controller and rdot > 0 and r >= r_inner and p[:2] @ ahat > 0:
            reason = 'inner'
        if burns and k <= burns[-1].k + 1:
            reason = None           # the last burn has not acted yet (1 s command-to-thrust delay)
        if reason is not None and k + 1 < n:
            # Nominal targeting: a parabola from u0 (along â) over to -u0 and back, mirroring
            # the cross-track offset w, so that it re-enters the threshold circle where it left.
            amag = np.linalg.norm(acc[k, :2])
            nhat = np.array([-ahat[1], ahat[0]])
            u0, w = max(p[:2] @ ahat, 0.3), p[:2] @ nhat
            speed = 2.0 * np.sqrt(amag * u0)
            target = -speed * ahat - (2.0 * w * amag / (2.0 * speed)) * nhat
            if reason == 'outer' and p[:2] @ ahat <= 0:
                target = -speed * p[:2] / r     # upstream exit: head back through the centre
            elif len(burns) % perturb_every == perturb_every - 1:
                target = target + 0.6 * speed * nhat
            dv = np.zeros(3)
            dv[:2] = target - v[:2]
            dv[2] = float(np.clip(-v[2], -0.5 * np.linalg.norm(dv[:2]), 0.5 * np.linalg.norm(dv[:2])))
            dv_real = dv * 1.01
            prop = MASS_KG * np.linalg.norm(dv_real) / ISP_G0
            on = MASS_KG * np.linalg.norm(dv) / THRUST_N / 4.0
            idx = (len(burns) * 4) % 16
            thruster[k, idx:idx + 4] = on
            burns.append(Burn(k, reason, dv, dv_real, prop))
            pending = burns[-1]
        p = p + v + 0.5 * acc[k]
        v = v + acc[k]
    sig_pos = np.array([0.1, 0.1, 170.0])
    sig_vel = np.array([1e-4, 1e-4, 0.07])
    sig_acc = np.array([1e-6, 1e-6, 1e-6])
    wobble = np.stack([np.sin(t / 37.0), np.cos(t / 53.0), np.sin(t / 71.0)], axis=1)
    spikes = np.zeros((n, 3))
    spikes[n // 3::max(n // 5, 1), :] = 2.0   # a few 4σ excursions: fraction inside 3σ < 1
    est_pos = pos + (2.0 * wobble + spikes) * sig_pos
    est_vel = vel + 1.5 * wobble * sig_vel
    est_acc = acc - 2.5 * wobble * sig_acc
    rejected = [(k, '/sensors/shear', 'not finite') for k in range(17, n, 211)]
    rejected += [(k, '/sensors/range', 'future time tag') for k in range(29, n, 503)]
    faults = [(k, 2, 'starshade_env', 'lockstep timeout: coasting without a burn')
              for k in range(101, n, 997)]
    return SynthRun(np.arange(n, dtype=np.int64) * NS, pos, vel, acc, est_pos, est_vel, est_acc,
                    sig_pos, sig_vel, sig_acc, thruster, burns, rejected, faults, DISTANCE_M, r_inner,
                    tuple(range(13, n, 97)))


# ----------------------------------------------------------------------------- serialisation

def _time(t_ns: int):
    return T['builtin_interfaces/msg/Time'](sec=int(t_ns // NS), nanosec=int(t_ns % NS))


def _header(t_ns: int, frame: str):
    return T['std_msgs/msg/Header'](stamp=_time(t_ns), frame_id=frame)


def _vec3(v):
    return T['geometry_msgs/msg/Vector3'](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _point(v):
    return T['geometry_msgs/msg/Point'](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _quat():
    return T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0)


def _odom(t_ns, frame, p, v, pos_var=None, vel_var=None):
    pc = np.zeros(36)
    vc = np.zeros(36)
    if pos_var is not None:
        pc[[0, 7, 14]] = pos_var
        vc[[0, 7, 14]] = vel_var
    pose = T['geometry_msgs/msg/PoseWithCovariance'](
        pose=T['geometry_msgs/msg/Pose'](position=_point(p), orientation=_quat()), covariance=pc)
    twist = T['geometry_msgs/msg/TwistWithCovariance'](
        twist=T['geometry_msgs/msg/Twist'](linear=_vec3(v), angular=_vec3((0, 0, 0))), covariance=vc)
    return T['nav_msgs/msg/Odometry'](header=_header(t_ns, frame), child_frame_id='starshade',
                                      pose=pose, twist=twist)


def _pose_cov(t_ns, p, cov):
    pose = T['geometry_msgs/msg/PoseWithCovariance'](
        pose=T['geometry_msgs/msg/Pose'](position=_point(p), orientation=_quat()), covariance=cov)
    return T['geometry_msgs/msg/PoseWithCovarianceStamped'](header=_header(t_ns, 'formation'), pose=pose)


def _imu(t_ns):
    z9 = np.zeros(9)
    return T['sensor_msgs/msg/Imu'](header=_header(t_ns, 'formation'), orientation=_quat(),
                                    orientation_covariance=z9, angular_velocity=_vec3((0, 0, 0.0349)),
                                    angular_velocity_covariance=z9, linear_acceleration=_vec3((0, 0, 0)),
                                    linear_acceleration_covariance=z9)


def _status(level, name, message, values):
    kv = [T['diagnostic_msgs/msg/KeyValue'](key=k, value=str(v)) for k, v in values.items()]
    return T['diagnostic_msgs/msg/DiagnosticStatus'](level=level, name=name, message=message,
                                                     hardware_id='', values=kv)


def _diag(t_ns, statuses):
    return T['diagnostic_msgs/msg/DiagnosticArray'](header=_header(t_ns, ''), status=statuses)


def messages(run: SynthRun):
    """Yield (topic, t_ns, message object) in tick order, as the graph would publish them."""
    n = len(run.t_ns)
    burns_at = {b.k: b for b in run.burns}
    exec_at = {b.k + 1: b for b in run.burns}
    rej_at: dict[int, list] = {}
    for k, topic, reason in run.rejected:
        rej_at.setdefault(k, []).append((topic, reason))
    fault_at: dict[int, list] = {}
    for k, level, name, message in run.faults:
        fault_at.setdefault(k, []).append((level, name, message))
    rng = np.random.default_rng(1)
    rejected_total = 0
    no_sample = set(run.no_sample_ticks)
    for k in range(n):
        t = int(run.t_ns[k]) + run.epoch_ns
        yield '/clock', t, T['rosgraph_msgs/msg/Clock'](clock=_time(t))
        yield '/truth/telescope', t, _odom(t, 'icrf', (1.5e11, 1e9, 0.0), (0.0, 3e4, 0.0))
        yield '/truth/relative', t, _odom(t, 'formation', run.pos[k], run.vel[k])
        yield '/truth/relative_accel', t, T['geometry_msgs/msg/AccelStamped'](
            header=_header(t, 'formation'),
            accel=T['geometry_msgs/msg/Accel'](linear=_vec3(run.acc[k]), angular=_vec3((0, 0, 0))))
        yield '/truth/attitude', t, _imu(t)
        cov = np.zeros(36)
        if k in no_sample:
            shear = _pose_cov(t, (0, 0, 0), np.r_[-1.0, np.zeros(35)])
            rng_msg = _pose_cov(t, (0, 0, 0), np.r_[-1.0, np.zeros(35)])
        else:
            cov[[0, 7]] = 0.01
            cov[[1, 6]] = 0.001
            shear = _pose_cov(t, (run.pos[k, 0] + rng.normal(0, 0.1), run.pos[k, 1] + rng.normal(0, 0.1), 0), cov)
            rc = np.zeros(36)
            rc[14] = 166.0 ** 2
            rng_msg = _pose_cov(t, (0, 0, run.pos[k, 2] + rng.normal(0, 166.0)), rc)
        yield '/sensors/shear', t, shear
        yield '/sensors/range', t, rng_msg
        yield '/sensors/attitude', t, _imu(t)
        yield '/gnc/estimate', t, _odom(t, 'formation', run.est_pos[k], run.est_vel[k],
                                        run.sig_pos ** 2, run.sig_vel ** 2)
        ac = np.zeros(36)
        ac[[0, 7, 14]] = run.sig_acc ** 2
        yield '/gnc/accel_estimate', t, T['geometry_msgs/msg/AccelWithCovarianceStamped'](
            header=_header(t, 'formation'),
            accel=T['geometry_msgs/msg/AccelWithCovariance'](
                accel=T['geometry_msgs/msg/Accel'](linear=_vec3(run.est_acc[k]), angular=_vec3((0, 0, 0))),
                covariance=ac))
        b = burns_at.get(k)
        yield '/gnc/delta_v_cmd', t, T['geometry_msgs/msg/Vector3Stamped'](
            header=_header(t, 'formation'), vector=_vec3(b.dv if b else (0, 0, 0)))
        layout = T['std_msgs/msg/MultiArrayLayout'](
            dim=[T['std_msgs/msg/MultiArrayDimension'](label='thruster', size=16, stride=16)], data_offset=0)
        yield '/gnc/thruster_cmd', t, T['std_msgs/msg/Float64MultiArray'](layout=layout, data=run.thruster[k].copy())
        est_status = [_status(0, 'estimator', 'ok', {})]
        for topic, reason in rej_at.get(k, []):
            rejected_total += 1
            est_status.append(_status(1, 'estimator', f'rejected {topic}: {reason}',
                                      {'topic': topic, 'reason': reason, 'rejected_total': rejected_total}))
        yield '/diagnostics', t, _diag(t, est_status)
        if b:
            r = float(np.hypot(*run.pos[k, :2]))
            yield '/diagnostics', t, _diag(t, [_status(0, 'deadband_controller', 'burn', {
                'reason': b.reason, 'lateral_dv_mps': float(np.linalg.norm(b.dv[:2])),
                'longitudinal_dv_mps': float(b.dv[2]), 'radius_m': r, 'planned_drift_s': 800.0})])
            yield '/diagnostics', t, _diag(t, [_status(0, 'thrust_allocator', 'allocation', {
                'residual_force_n': 0.0, 'residual_torque_nm': 0.0, 'active_thrusters': 4,
                'propellant_kg': b.propellant_kg})])
        e = exec_at.get(k)
        if e:
            yield '/diagnostics', t, _diag(t, [_status(0, 'starshade_env', 'burn executed', {
                'start_s': k, 'delta_v_x_mps': e.dv_real[0], 'delta_v_y_mps': e.dv_real[1],
                'delta_v_z_mps': e.dv_real[2], 'propellant_kg': e.propellant_kg})])
        if k in fault_at:
            yield '/diagnostics', t, _diag(t, [_status(lv, nm, msg, {}) for lv, nm, msg in fault_at[k]])


def write_bag(run: SynthRun, path: Path, *, storage: str = 'mcap', summary: bool = True) -> Path:
    """Write the run to `path` (a new bag directory); with summary=True also write
    `summary.json` next to it with the nominal distance and targeting radius."""
    path = Path(path)
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        if run.epoch_ns:
            w.set_custom_data('starshade.epoch_ros_ns', str(run.epoch_ns))
        conns = {topic: w.add_connection(topic, msgtype, typestore=TS) for topic, msgtype in TOPIC_TYPES.items()}
        for topic, t_ns, msg in messages(run):
            w.write(conns[topic], t_ns, TS.serialize_cdr(msg, TOPIC_TYPES[topic]))
    if summary:
        (path.parent / 'summary.json').write_text(json.dumps(
            {'formation_distance_m': run.distance_m, 'targeting_radius_m': run.radius_m}))
    return path
