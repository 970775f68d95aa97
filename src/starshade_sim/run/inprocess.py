"""Running one run in-process: the same cores the nodes wrap, stepped by a plain loop in the
lockstep order, exchanging the same dataclasses the nodes convert to and from messages."""
from __future__ import annotations

import math
import resource
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from starshade_gnc.config import AllocatorConfig, ControllerConfig, EstimatorConfig
from starshade_msgs_py import cdr, jsonio
from starshade_msgs_py.decode import published_estimate
from starshade_msgs_py.interfaces import EstimatorCore
from starshade_msgs_py.params import component_rng
from starshade_msgs_py.plugins import load_plugin
from starshade_msgs_py.stamps import to_ros_ns
from starshade_msgs_py.topics import (
    NODE_ALLOCATOR,
    NODE_ATTITUDE,
    NODE_CONTROLLER,
    NODE_ENV,
    NODE_ESTIMATOR,
    NODE_RANGE,
    NODE_SHEAR,
)
from starshade_msgs_py.types import DeltaVCommand, Diagnostic, StateEstimate, Truth
from starshade_sensing.attitude import AttitudeSensor
from starshade_sensing.config import AttitudeSensorConfig, RangeConfig, ShearConfig
from starshade_sensing.range import RangeSensor
from starshade_sensing.shear import ShearSensor
from starshade_sim.bag.writer import BagWriter
from starshade_sim.run.graph import Interrupted, StopRequest
from starshade_sim.run.setup import SCHEDULE_KEY, RunSetup, live_parameters
from starshade_sim.run.summary import RunStats

_NONE: list[Diagnostic] = []        # a tick's diagnostics of a node that has none (never appended to)


def run_inprocess(setup: RunSetup, bag_path: Path | None = None, storage: str = 'mcap',
                  progress: Callable[[float, float], None] | None = None,
                  observer: Callable[[Truth, StateEstimate, DeltaVCommand, EstimatorCore], None] | None = None,
                  stop: StopRequest | None = None) -> dict[str, Any]:
    """Run the lockstep loop without DDS. With `bag_path`, every message the nodes would publish
    is encoded to CDR and written to a rosbag2 bag. `observer(truth, estimate, command,
    estimator)` is called every tick with the truth at the tick, the published estimate, the
    controller's command and the estimator core (e.g. its `last_nis`), for analyses that need more
    than the summary; it must not change them. Returns the run's statistics. Once `stop` (set by
    the caller's signal handler) is requested the loop ends after the current tick and raises
    `Interrupted` with the statistics of the ticks run in its `stats`, the bag closed."""
    p, seed = setup.node_params, setup.seed
    env = setup.environment
    shear_sensor = ShearSensor(ShearConfig.from_params(p[NODE_SHEAR]), component_rng(seed, NODE_SHEAR))
    range_sensor = RangeSensor(RangeConfig.from_params(p[NODE_RANGE]), component_rng(seed, NODE_RANGE))
    attitude_sensor = AttitudeSensor(AttitudeSensorConfig.from_params(p[NODE_ATTITUDE]),
                                     component_rng(seed, NODE_ATTITUDE))
    estimator = load_plugin(NODE_ESTIMATOR, p[NODE_ESTIMATOR]['plugin'])(EstimatorConfig.from_params(p[NODE_ESTIMATOR]))
    controller = load_plugin(NODE_CONTROLLER, p[NODE_CONTROLLER]['plugin'])(
        ControllerConfig.from_params(p[NODE_CONTROLLER]))
    allocator = load_plugin(NODE_ALLOCATOR, p[NODE_ALLOCATOR]['plugin'])(AllocatorConfig.from_params(p[NODE_ALLOCATOR]))
    stats = RunStats(p[NODE_ENV]['formation.distance_m'], p[NODE_CONTROLLER]['targeting_radius_m'])
    recorder = _InProcessRecorder(bag_path, storage, setup.epoch_ros_ns) if bag_path is not None else None
    # Live parameter sets (--set-at): queued before tick T, put in force by each node at the
    # start of its tick T, exactly as the node shells do (starshade_msgs_py.live).
    live = live_parameters(p)
    schedule: dict[int, dict[str, dict[str, Any]]] = {}
    for tick, node, key, value in jsonio.loads(p[NODE_ENV][SCHEDULE_KEY]):
        schedule.setdefault(int(tick), {}).setdefault(node, {})[key] = value
    cores: dict[str, Any] = {NODE_SHEAR: shear_sensor, NODE_RANGE: range_sensor, NODE_ATTITUDE: attitude_sensor,
                             NODE_ESTIMATOR: estimator, NODE_CONTROLLER: controller, NODE_ALLOCATOR: allocator}

    def changes(node: str, t_ns: int) -> list[Diagnostic]:
        config, diags = live[node].apply(t_ns)
        if config is not None:
            cores[node].config = config
        return diags

    wall0 = time.perf_counter()
    previous_command = None
    try:
        for k in range(setup.ticks):
            if stop is not None:
                stop.check()
            due = schedule.pop(k, None)
            if due:
                for node, updates in due.items():
                    reason = live[node].propose(updates)
                    if reason is not None:      # build_schedule checked the same sets in this order
                        raise RuntimeError(f'scheduled set refused: {reason}')
            truth = env.truth()
            t_ns = truth.stamp_ns
            # Only a node with a set due this tick has anything to put in force. Each node's
            # changes depend on its own queue alone, so applying them all here, before any core
            # steps, is what the node shells do at the start of their ticks.
            new = {node: changes(node, t_ns) for node in due} if due else None
            relative, relative_accel = truth.relative, truth.relative_accel
            shear = shear_sensor.observe(relative, relative_accel)
            range_ = range_sensor.observe(relative, relative_accel)
            attitude = attitude_sensor.observe(truth.attitude)
            est = estimator.step(t_ns, shear, range_, previous_command)
            estimate = published_estimate(est.estimate, share_vectors=True)    # est.estimate is not used again
            ctl = controller.step(estimate)     # its reason reaches the summary in its 'burn' diagnostic
            command = ctl.command
            if observer is not None:
                observer(truth, estimate, command, estimator)
            alloc = allocator.step(command, attitude)
            thrusters = alloc.thrusters
            env_diags = env.step(thrusters)
            if new is not None:
                diagnostics = (new.get(NODE_SHEAR, []) + new.get(NODE_RANGE, []) + new.get(NODE_ATTITUDE, []),
                               new.get(NODE_ESTIMATOR, []) + est.diagnostics,
                               new.get(NODE_CONTROLLER, []) + ctl.diagnostics,
                               new.get(NODE_ALLOCATOR, []) + alloc.diagnostics,
                               new.get(NODE_ENV, []) + env_diags)
            else:
                diagnostics = (_NONE, est.diagnostics, ctl.diagnostics, alloc.diagnostics, env_diags)
            stats.add_tick(relative, relative_accel, thrusters, diagnostics)
            if recorder is not None:
                recorder.tick(t_ns, truth, shear, range_, attitude, estimate, command, thrusters, diagnostics)
            previous_command = command
            if progress is not None and (k % 60 == 0 or k == setup.ticks - 1):
                progress(k + 1.0, stats.last_lateral_m)
    except Interrupted as e:
        e.stats = _statistics(stats, setup, env, recorder, wall0)
        raise
    finally:
        if recorder is not None:
            recorder.close()
    return _statistics(stats, setup, env, recorder, wall0)


def _statistics(stats: RunStats, setup: RunSetup, env, recorder, wall0: float) -> dict[str, Any]:
    wall = time.perf_counter() - wall0
    out = stats.summary()
    out.update(wall_s=wall, realtime_factor=stats.ticks / wall if wall > 0 else math.inf,
               mode='inprocess', propellant_used_kg_truth=float(env.propellant_used_kg),
               peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
    if recorder is not None:
        out['bag_messages'] = dict(recorder.writer.counts)
    return out


class _InProcessRecorder:
    """Writes exactly the bytes each node would publish at this tick, in the order they would,
    stamped in ROS time from `epoch_ns` (the nodes' `epoch_ros_ns`), as the recorder logs it:
    encoded by `starshade_msgs_py.cdr` (the bytes rclpy's serializer writes for the node shells'
    messages, without building them), so that a bag needs no ROS either."""

    def __init__(self, path: Path, storage: str, epoch_ns: int):
        self.epoch_ns = epoch_ns
        self.writer = BagWriter(path, storage, epoch_ns=epoch_ns)
        self._write = self.writer.write

    def tick(self, t_ns, truth, shear, range_, attitude, estimate, command, thrusters,
             diagnostics: tuple[list[Diagnostic], ...]) -> None:
        w, epoch = self._write, self.epoch_ns
        log_ns = to_ros_ns(t_ns, epoch)      # the recorder logs each message at its tick's /clock
        w('/clock', log_ns, cdr.clock_cdr(t_ns, epoch))
        w('/truth/telescope', log_ns, cdr.telescope_cdr(truth.telescope, epoch))
        w('/truth/relative', log_ns, cdr.relative_cdr(truth.relative, epoch))
        w('/truth/relative_accel', log_ns, cdr.accel_cdr(truth.relative_accel, epoch))
        w('/truth/attitude', log_ns, cdr.attitude_cdr(truth.attitude, epoch))
        w('/sensors/shear', log_ns, cdr.shear_cdr(shear, t_ns, epoch))
        w('/sensors/range', log_ns, cdr.range_cdr(range_, t_ns, epoch))
        w('/sensors/attitude', log_ns, cdr.attitude_cdr(attitude, epoch))
        odometry, accel = cdr.estimate_cdrs(estimate, epoch)
        w('/gnc/estimate', log_ns, odometry)
        w('/gnc/accel_estimate', log_ns, accel)
        w('/gnc/delta_v_cmd', log_ns, cdr.delta_v_cdr(command, epoch))
        w('/gnc/thruster_cmd', log_ns, cdr.thruster_cdr(thrusters, epoch))
        for diags in diagnostics:
            if diags:
                w('/diagnostics', log_ns, cdr.diagnostics_cdr(diags, t_ns, epoch))

    def close(self) -> None:
        self.writer.close()
