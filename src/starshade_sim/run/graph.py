"""A DDS run: every node of the graph as its own process (started with this interpreter), plus a
small monitor node in the orchestrator's process that follows the run (progress, the last
published estimate for restarts). Crashed nodes other than the environment are restarted; for a
restarted recorder the environment holds the lockstep until it is ready (`lockstep.hold_path`),
and the bag goes on in a new split file."""
from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import time
from collections import deque
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from starshade_msgs_py import jsonio
from starshade_msgs_py.decode import delta_v_from_msg, estimate_from_msgs, stamp_ns
from starshade_msgs_py.diagnostics import DiagMessage
from starshade_msgs_py.stamps import NS_PER_S, ns_to_s
from starshade_msgs_py.topics import (
    ALL_TOPICS,
    GRAPH_NODES,
    NODE_ALLOCATOR,
    NODE_ATTITUDE,
    NODE_CONTROLLER,
    NODE_ENV,
    NODE_ESTIMATOR,
    NODE_RANGE,
    NODE_RECORDER,
    NODE_SHEAR,
)
from starshade_sim.run.scenario import write_params_file
from starshade_sim.run.setup import RunSetup

# Each node's module, its entry point (as the console scripts in pyproject.toml: a process of its
# own) and its node class (what a composed run instantiates in one process).
NODE_CODE = {
    NODE_ENV: ('starshade_env.node', 'main', 'EnvironmentNode'),
    NODE_SHEAR: ('starshade_sensing.nodes', 'shear_main', 'ShearSensorNode'),
    NODE_RANGE: ('starshade_sensing.nodes', 'range_main', 'RangeSensorNode'),
    NODE_ATTITUDE: ('starshade_sensing.nodes', 'attitude_main', 'AttitudeSensorNode'),
    NODE_ESTIMATOR: ('starshade_gnc.nodes', 'estimator_main', 'EstimatorNode'),
    NODE_CONTROLLER: ('starshade_gnc.nodes', 'controller_main', 'ControllerNode'),
    NODE_ALLOCATOR: ('starshade_gnc.nodes', 'allocator_main', 'AllocatorNode'),
    NODE_RECORDER: ('starshade_sim.run.recorder', 'main', 'RecorderNode'),
}
MAX_RESTARTS = 3        # per node and run
STOP_TIMEOUT_S = 10.0   # SIGINT, then SIGKILL after this
UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'   # rmw's node name of an endpoint whose node is not known yet
DISCOVERY_WAIT_S = 3.0  # how long the domain check listens before deciding the domain is free
# Without a new tick for 3 lockstep timeouts + this margin (wall s) the orchestrator calls the run
# stalled: the environment itself coasts after `lockstep.timeout_s`, so only a hung environment
# (or DDS) gets here; the margin covers a loaded machine.
STALL_MARGIN_S = 30.0
# The environment's start timeout runs from its own start, which on a loaded machine can come long
# after the launch (importing rclpy in 8 processes at once); if it never shows up in the graph:
ENV_APPEARANCE_TIMEOUT_S = 120.0
# A restarted recorder is a process start of the same kind (plus reading the bag so far): while the
# environment holds the lockstep for it, no tick is expected, and the run is stalled only after this.
HOLD_TIMEOUT_S = ENV_APPEARANCE_TIMEOUT_S
HOLD_FILE = 'lockstep.hold'     # in the run directory: its presence holds the environment's next tick


class Interrupted(Exception):
    """SIGINT or SIGTERM reached the orchestrator (`signum`: which one)."""

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.stats: dict[str, Any] = {}     # an in-process run's statistics of the ticks run


class StopRequest:
    """What a signal handler sets (`request`) and the run loops poll: a handler that only records
    the signal can fire at any instant, also inside rclpy's C++ calls, without an exception
    crossing them; the loop then stops the run cleanly."""

    def __init__(self):
        self.signum: int | None = None

    def request(self, signum: int, frame=None) -> None:
        """Signal handler: remember the first signal."""
        if self.signum is None:
            self.signum = signum

    def check(self) -> None:
        """Raise `Interrupted` once a stop was requested."""
        if self.signum is not None:
            raise Interrupted(self.signum)


class DomainBusy(Exception):
    """The ROS domain already holds nodes of another run."""


# Fast DDS's own settings, which a user may give instead: then the run keeps them.
_USER_TRANSPORT_SETTINGS = ('FASTDDS_BUILTIN_TRANSPORTS', 'FASTRTPS_DEFAULT_PROFILES_FILE',
                            'FASTDDS_DEFAULT_PROFILES_FILE')


def node_transport(environ: Mapping[str, str]) -> dict[str, str]:
    """The Fast DDS transport of a process-per-node run's processes: UDP over the loopback only,
    without Fast DDS's shared-memory transport, unless `environ` chooses a transport itself.

    A node killed with SIGKILL leaves its shared-memory ports as they were at that instant; Fast
    DDS 2.14's transport can then block the processes that share them (eProsima/Fast-DDS issue
    5469: killing one subscriber stops the others, even after it is restarted). Restarting killed
    nodes is what this mode is for. Over UDP a tick costs the same here (docs/reliability.md).
    """
    if any(k in environ for k in _USER_TRANSPORT_SETTINGS):
        return {}
    return {'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}


def node_command(node: str, params_file: Path) -> list[str]:
    """The command line that starts `node` with `params_file`."""
    module, func, _ = NODE_CODE[node]
    # An interrupt while the node still imports (stop_all of a run that is just starting) ends it
    # with the interrupt's exit code and no traceback.
    body = (f'try:\n    from {module} import {func}\n    code = {func}()\n'
            f'except KeyboardInterrupt:\n    code = 130\nraise SystemExit(code)')
    return [sys.executable, '-c', body, '--ros-args', '--params-file', str(params_file)]


def graph_params(setup: RunSetup, bag_path: Path | None, storage: str, stats_path: Path,
                 realtime: bool = False, foxglove_port: int | None = None) -> dict[str, dict[str, Any]]:
    """Every node's parameters for a DDS run, the recorder's included (it serves Foxglove on
    `foxglove_port` if given)."""
    params = {**setup.node_params}
    params[NODE_ENV] = {**params[NODE_ENV], 'realtime': bool(realtime),
                        'lockstep.hold_path': str(stats_path.with_name(HOLD_FILE))}
    params[NODE_RECORDER] = {
        'seed': setup.seed, 'epoch_ros_ns': setup.epoch_ros_ns, 'use_sim_time': True,
        'bag_path': str(bag_path) if bag_path else '', 'storage': storage, 'stats_path': str(stats_path), 'resume': False,
        'formation_distance_m': params[NODE_ENV]['formation.distance_m'],
        'targeting_radius_m': params[NODE_CONTROLLER]['targeting_radius_m'],
        'foxglove_port': -1 if foxglove_port is None else foxglove_port,
        # the run's opt-in (the recorder has no scenario section of its own): the environment's
        'accept_fault_injector': params[NODE_ENV]['accept_fault_injector'],
    }
    return params


class GraphRun:
    """Start the graph, follow it until the environment ends the run, stop everything."""

    def __init__(self, setup: RunSetup, out: Path, bag_path: Path | None, storage: str, realtime: bool,
                 domain: int, foxglove_port: int | None = None):
        self.setup, self.out, self.domain = setup, out, domain
        self.epoch_ns = setup.epoch_ros_ns      # what the monitor's decoders remove from the stamps
        self.stats_path = out / 'recorder_stats.json'
        self.params = graph_params(setup, bag_path, storage, self.stats_path, realtime, foxglove_port)
        self.params_file = out / 'params.yaml'
        write_params_file(self.params_file, self.params)
        self.logs = out / 'logs'
        self.logs.mkdir(exist_ok=True)
        # What every process of the graph, the monitor included, adds to the environment.
        self.graph_env = {'ROS_DOMAIN_ID': str(domain), **node_transport(os.environ)}
        self.child_env = dict(os.environ, **self.graph_env)
        self.procs: dict[str, subprocess.Popen] = {}
        self.restarts: dict[str, list[dict]] = {n: [] for n in NODE_CODE}
        self.peak_rss_mb = 0.0
        # (node, pid) -> its CPU seconds at the last sample: /proc forgets a process once it is
        # reaped, and the environment and the recorder end by themselves before the run's end.
        self._cpu_seen: dict[tuple[str, int], float] = {}
        self.sim_time_s = 0.0
        self.lateral_m = 0.0
        self._first_tick_wall: float | None = None
        self._env_seen_wall: float | None = None     # when the environment node joined the graph
        self._last_tick_wall = 0.0
        self.end_reason: str | None = None     # one line: why the run did not complete
        # The estimator's last few estimates by stamp, both halves: killed between publishing a
        # tick's odometry and its acceleration, it leaves the newest odometry without its pair.
        self._odoms: dict[int, Any] = {}
        self._accels: dict[int, Any] = {}
        self._commands: dict[int, Any] = {}     # the last few /gnc/delta_v_cmd messages by stamp (ns)
        self._states: dict[str, dict[str, str]] = {}    # node -> values of its last `state` event (not the estimator's)
        # The estimator's last few state events: the monitor may hear the event of a tick before
        # that tick's estimate, and a restart resumes from the newest event the estimate includes.
        self._estimator_states: deque[dict[str, str]] = deque(maxlen=3)
        self._hold_since: float | None = None   # wall time the lockstep hold for a restart began
        self._last_burn_s: float | None = None          # the controller's last burn decision (sim s)
        self._callbacks = 0

    # ----------------------------------------------------------------- monitor node
    def _make_monitor(self):
        # rclpy is imported here, not at the top, so that importing this module (the orchestrator
        # and the campaign code do, for an in-process run too) does not need ROS.
        import rclpy  # noqa: PLC0415
        from rclpy.executors import SingleThreadedExecutor  # noqa: PLC0415
        from rclpy.signals import SignalHandlerOptions  # noqa: PLC0415

        from starshade_ros.node import checked_subscription  # noqa: PLC0415

        os.environ.update(self.graph_env)
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)   # our own SIGINT/SIGTERM handling
        # A name of its own: the domain check tells this monitor's endpoints from everyone else's.
        node = rclpy.create_node(f'run_formation_monitor_{os.getpid()}')

        def on_truth(msg):
            self._callbacks += 1
            if self._first_tick_wall is None:
                self._first_tick_wall = time.perf_counter()
            p = msg.pose.pose.position
            t_s = ns_to_s(stamp_ns(msg, self.epoch_ns))
            if t_s > self.sim_time_s or self._last_tick_wall == 0.0:
                self._last_tick_wall = time.perf_counter()
            self.sim_time_s = t_s
            self.lateral_m = float((p.x ** 2 + p.y ** 2) ** 0.5)

        def keep_recent(recent: dict[int, Any], msg, keep: int = 3) -> None:
            recent[stamp_ns(msg, self.epoch_ns)] = msg
            while len(recent) > keep:
                del recent[min(recent)]

        def on_odom(msg):
            self._callbacks += 1
            keep_recent(self._odoms, msg)

        def on_accel(msg):
            self._callbacks += 1
            keep_recent(self._accels, msg)

        def on_command(msg):
            self._callbacks += 1
            keep_recent(self._commands, msg, keep=4)
        def on_diagnostics(msg):
            # Low rate (events and 1 Hz heartbeats): the state a restarted core resumes from.
            self._callbacks += 1
            for status in msg.status:
                if status.message == DiagMessage.STATE:
                    values = {kv.key: kv.value for kv in status.values}
                    if status.name == NODE_ESTIMATOR:
                        self._estimator_states.append(values)
                    else:
                        self._states[status.name] = values
                elif status.name == NODE_CONTROLLER and status.message == DiagMessage.BURN:
                    self._last_burn_s = ns_to_s(stamp_ns(msg, self.epoch_ns))
        # Only the graph's own messages: a foreign one must not become a restarted node's state.
        for topic, callback in (('/diagnostics', on_diagnostics), ('/truth/relative', on_truth),
                                ('/gnc/estimate', on_odom), ('/gnc/accel_estimate', on_accel),
                                ('/gnc/delta_v_cmd', on_command)):
            checked_subscription(node, topic, callback, lambda *foreign: None, lambda: None)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        return rclpy, node, executor

    def _spin(self, executor, timeout_s: float) -> None:
        """Wait up to `timeout_s` for the monitor's messages, then take every one already
        queued: one callback per spin would let the monitor fall many ticks behind a fast run,
        and restart an estimator from an estimate that old."""
        executor.spin_once(timeout_sec=timeout_s)
        budget = time.monotonic() + 0.2
        while time.monotonic() < budget:
            before = self._callbacks
            executor.spin_once(timeout_sec=0.0)
            if self._callbacks == before:
                return

    def _last_estimate(self):
        """The last complete published estimate (position/velocity and acceleration of one stamp)."""
        complete = set(self._odoms) & set(self._accels)
        if not complete:
            return None
        t = max(complete)
        return estimate_from_msgs(self._odoms[t], self._accels[t], self.epoch_ns)

    def _unapplied_burn(self, estimate):
        """The burn command an estimate does not include yet (the controller's command of its own
        tick or of the tick before, which a restarted estimator would otherwise never hear of),
        or None."""
        recent = [delta_v_from_msg(m, self.epoch_ns) for t, m in sorted(self._commands.items())
                  if t >= estimate.stamp_ns - NS_PER_S]
        burns = [c for c in recent if c.is_burn]
        return burns[-1] if burns else None

    def _domain_in_use(self, node, executor, wait_s: float = DISCOVERY_WAIT_S) -> str | None:
        """Why the domain cannot hold this run, or None: after a discovery wait, nodes of a
        formation run, or anyone but this monitor publishing or subscribing a topic of the
        contract (/clock included): any of them could feed the run or be fed by it."""
        deadline = time.monotonic() + wait_s
        found = None
        while time.monotonic() < deadline:     # let discovery see whoever is there
            self._spin(executor, 0.05)
            found = self._domain_users(node)
            # Only a formation run's node names end the wait early. Anything else waits the whole
            # window: an endpoint is discovered before its node's name, and a foreign listener on
            # /clock is often discovered before the formation run it listens to.
            if found and found.startswith(self._formation_prefix):
                break
        return found.replace(UNKNOWN_NODE, 'a participant without a node name') if found else None

    @property
    def _formation_prefix(self) -> str:
        return f'ROS_DOMAIN_ID {self.domain} already has nodes of a formation run'

    def _domain_users(self, node) -> str | None:
        ours = sorted(set(NODE_CODE) & set(node.get_node_names()))
        if ours:
            return f'{self._formation_prefix} ({", ".join(ours)})'
        me = node.get_name()
        for topic in ALL_TOPICS:
            for role, endpoints in (('published', node.get_publishers_info_by_topic(topic.name)),
                                    ('subscribed', node.get_subscriptions_info_by_topic(topic.name))):
                others = sorted({e.node_name for e in endpoints if e.node_name != me})
                if others:
                    return (f'ROS_DOMAIN_ID {self.domain} is in use: {topic.name} is {role} by '
                            f'{", ".join(others)}')
        return None

    # ----------------------------------------------------------------- processes
    def _start(self, node: str, params_file: Path) -> None:
        # The child holds its own copy of the log's descriptor; ours can close at once. preexec_fn
        # only calls prctl (async-signal-safe), the one way to tie a child's life to ours. Its own
        # process group: a terminal's Ctrl-C reaches the orchestrator alone, which stops the nodes
        # in order (stop_all) instead of every process at once, some of them still importing.
        with open(self.logs / f'{node}.log', 'ab') as log:
            self.procs[node] = subprocess.Popen(node_command(node, params_file), env=self.child_env, stdout=log,
                                                stderr=subprocess.STDOUT, process_group=0,
                                                preexec_fn=_die_with_parent)  # noqa: PLW1509

    def _restart(self, node: str) -> None:
        """A crashed node comes back with its parameters (the estimator also with its last
        published estimate); the ticks it misses time out in the environment's lockstep. For the
        recorder the lockstep is held first, before the next tick, until the new recorder is
        ready: it continues the bag in a new split file and lists the ticks no file holds."""
        code = self.procs[node].returncode
        self.restarts[node].append({'sim_time_s': self.sim_time_s, 'exit_code': code})
        node_params = {node: dict(self.params[node])}
        estimate = self._last_estimate() if node == NODE_ESTIMATOR else None
        if estimate is not None:
            included = [s for s in self._estimator_states if int(s['stamp_ns']) <= estimate.stamp_ns]
            node_params[node].update(restore_params(estimate, self._unapplied_burn(estimate),
                                                    included[-1] if included else None))
        if node == NODE_CONTROLLER:
            node_params[node]['restore.state'] = jsonio.dumps(self._controller_state())
        if node == NODE_RECORDER:
            (self.out / HOLD_FILE).write_text(NODE_RECORDER)
            node_params[node]['resume'] = True
            self._hold_since = time.perf_counter()
        restart_file = self.out / f'params.restart-{node}-{len(self.restarts[node])}.yaml'
        write_params_file(restart_file, node_params)
        print(f'\nwarning: node {node} died (code {code}) at sim time {self.sim_time_s:.0f} s; restarting it',
              file=sys.stderr)
        self._start(node, restart_file)

    def _recorder_restartable(self) -> bool:
        # A killed sqlite3 writer leaves nothing to continue from (its open transaction rolls
        # back); mcap keeps every chunk written.
        return self.params[NODE_RECORDER]['storage'] == 'mcap'

    def _controller_state(self) -> dict[str, str]:
        """What the graph last published of the controller's state: its last `state` event
        (calibration on) and the time of its last burn."""
        state = dict(self._states.get(NODE_CONTROLLER, {}))
        if self._last_burn_s is not None:       # a burn is published with (or after) its state event
            state['last_burn_s'] = jsonio.dumps(self._last_burn_s)
        return state

    def _dead(self) -> list[str]:
        # The recorder ends by itself (code 0) once it has every tick of a finished run.
        return [n for n, p in self.procs.items()
                if p.poll() is not None and not (n == NODE_RECORDER and p.returncode == 0)]

    def stop_all(self) -> None:
        """SIGTERM everyone (the recorder closes its bag), then SIGKILL what is still alive.
        SIGTERM rather than SIGINT: a node still in the interpreter's start-up, before rclpy
        handles the signal, ends silently by its default action instead of with a traceback."""
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_TIMEOUT_S
        for p in self.procs.values():
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

    # ----------------------------------------------------------------- the run
    def _stalled(self, now: float, started: float) -> str | None:
        """Why the run is stalled (no tick 0 long after the environment's own start timeout, or no
        new tick for long after its lockstep timeout), or None."""
        env = self.params[NODE_ENV]
        if self._first_tick_wall is None:
            if self._env_seen_wall is None:
                if now - started > ENV_APPEARANCE_TIMEOUT_S:
                    return f'the graph did not reach tick 0: no environment node in {now - started:.0f} s'
            elif now - self._env_seen_wall > env['lockstep.start_timeout_s'] + STALL_MARGIN_S:
                return f'the graph did not reach tick 0 in {now - started:.0f} s'
        elif self._hold_since is not None:
            if now - self._hold_since > HOLD_TIMEOUT_S:
                return (f'stalled at sim time {self.sim_time_s:.0f} s: the lockstep was held {now - self._hold_since:.0f} s '
                        f'for the restarted {NODE_RECORDER}, which never became ready')
        elif now - self._last_tick_wall > 3 * env['lockstep.timeout_s'] + STALL_MARGIN_S:
            return f'stalled at sim time {self.sim_time_s:.0f} s (no tick for {now - self._last_tick_wall:.0f} s)'
        return None

    def _sample_cpu(self) -> None:
        """Note each live node process's CPU time (a node's total sums its restarts; one that exited
        since the last sample, every 0.5 s, misses what it used after it)."""
        for node, p in self.procs.items():
            cpu = _cpu_s(p.pid)
            if cpu > 0.0:
                self._cpu_seen[(node, p.pid)] = cpu

    def _env_failure(self, code: int) -> str:
        log = self.logs / f'{NODE_ENV}.log'
        if self._first_tick_wall is None:
            return f'the graph did not reach tick 0: the environment exited with code {code}; see {log}'
        return f'the environment exited with code {code} at sim time {self.sim_time_s:.0f} s; see {log}'

    def run(self, progress=None, stop: StopRequest | None = None) -> tuple[dict, bool, bool]:
        """Returns the recorder's statistics (of an interrupted run too: the recorder closes its
        bag and writes them on SIGINT), whether the run completed, and whether it was interrupted.
        A run that did not complete leaves its one-line reason in `end_reason`. `stop` (set by
        the caller's signal handler) is polled between steps: the run then ends as interrupted."""
        stop = stop or StopRequest()
        rclpy, monitor, executor = self._make_monitor()
        completed = interrupted = False
        wall0 = time.perf_counter()
        cpu: dict[str, float] = {}
        try:
            stop.check()
            busy = self._domain_in_use(monitor, executor)
            if busy:
                raise DomainBusy(f'{busy}; use another --domain-id')
            for node in (*GRAPH_NODES, NODE_RECORDER):
                self._start(node, self.params_file)
            wall0 = time.perf_counter()
            next_sample = 0.0
            while True:
                stop.check()
                self._spin(executor, 0.1)
                if progress:
                    progress.update(self.sim_time_s, self.lateral_m)
                if time.monotonic() >= next_sample:
                    next_sample = time.monotonic() + 0.5
                    self.peak_rss_mb = max(self.peak_rss_mb, sum(_rss_mb(p.pid) for p in self.procs.values()))
                    self._sample_cpu()
                env_code = self.procs[NODE_ENV].poll()
                if env_code is not None:
                    completed = env_code == 0
                    if not completed:
                        self.end_reason = self._env_failure(env_code)
                    break
                dead = self._dead()
                fatal = [n for n in dead if len(self.restarts[n]) >= MAX_RESTARTS
                         or (n == NODE_RECORDER and not self._recorder_restartable())]
                if fatal:
                    self.end_reason = (f'node {fatal[0]} exited with code {self.procs[fatal[0]].returncode} '
                                       f'at sim time {self.sim_time_s:.0f} s; see {self.logs / (fatal[0] + ".log")}')
                    break
                if self._env_seen_wall is None and NODE_ENV in monitor.get_node_names():
                    self._env_seen_wall = time.perf_counter()
                if self._hold_since is not None and not (self.out / HOLD_FILE).exists():
                    self._hold_since = None     # released: the held tick is out, the stall watch runs again
                    self._last_tick_wall = time.perf_counter()
                stalled = self._stalled(time.perf_counter(), wall0)
                if stalled:
                    self.end_reason = stalled
                    break
                for node in dead:
                    self._restart(node)
            recorder_deadline = time.monotonic() + 30.0
            while completed and self.procs[NODE_RECORDER].poll() is None and time.monotonic() < recorder_deadline:
                stop.check()
                time.sleep(0.05)
            stop.check()
        except Interrupted as e:
            interrupted = True
            self.end_reason = f'interrupted by {e} at sim time {self.sim_time_s:.0f} s'
        finally:
            wall = time.perf_counter() - wall0
            self._sample_cpu()
            cpu = {n: round(sum(c for (node, _), c in self._cpu_seen.items() if node == n), 2) for n in self.procs}
            self.stop_all()
            (self.out / HOLD_FILE).unlink(missing_ok=True)      # a run that ended while held
            executor.shutdown()
            monitor.destroy_node()
            rclpy.try_shutdown()
        stats, completed = self._run_statistics(wall0, wall, completed, 'dds', cpu)
        return stats, completed, interrupted

    def _run_statistics(self, wall0: float, wall: float, completed: bool, mode: str,
                        cpu: dict[str, float]) -> tuple[dict[str, Any], bool]:
        """The recorder's statistics with the run's timings, mode, memory, CPU and restarts, and
        whether the run completed: not when the recorder neither saw nor listed as a gap every tick."""
        stats = jsonio.loads(self.stats_path.read_text()) if self.stats_path.is_file() else {}
        if stats:
            startup = (self._first_tick_wall or wall0) - wall0
            loop = wall - startup
            stats.update(wall_s=loop, startup_s=startup, realtime_factor=stats['ticks'] / loop if loop > 0 else 0.0,
                         mode=mode, domain_id=self.domain, peak_rss_total_mb=self.peak_rss_mb,
                         cpu_s_by_node=cpu, restarts={n: r for n, r in self.restarts.items() if r})
        if completed and recorded_or_listed(stats) != self.setup.ticks:
            completed = False
            self.end_reason = (f'the recorder saw {stats.get("ticks", 0)} of {self.setup.ticks} ticks'
                               if stats else 'the recorder wrote no statistics')
        return stats, completed


def unrecorded_ticks(stats: dict[str, Any]) -> int:
    """Ticks that ran but reached no bag file (a killed recorder's `recording_gaps`)."""
    return sum(g['ticks'] for g in stats.get('recording_gaps', ()))


def recorded_or_listed(stats: dict[str, Any]) -> int:
    """Ticks the statistics hold plus the ticks listed as not recorded: every tick that ran."""
    return stats.get('ticks', 0) + unrecorded_ticks(stats)


def restore_params(estimate, burn=None, state: dict[str, str] | None = None) -> dict[str, Any]:
    """Estimator parameters that resume the filter from a published estimate and, if given, the
    burn command it does not include yet (a `DeltaVCommand`) and the values of the filter's last
    `state` event (what the estimate does not publish)."""
    out = {'restore.stamp_ns': int(estimate.stamp_ns), 'restore.position_m': estimate.position.tolist(),
           'restore.velocity_mps': estimate.velocity.tolist(),
           'restore.acceleration_mps2': estimate.acceleration.tolist(),
           'restore.covariance': estimate.covariance.ravel().tolist()}
    if burn is not None:
        out.update({'restore.burn_stamp_ns': int(burn.stamp_ns), 'restore.burn_delta_v_mps': burn.delta_v.tolist()})
    if state is not None:
        out['restore.state'] = jsonio.dumps(state)
    return out


def _die_with_parent() -> None:
    """Children get SIGTERM (and close cleanly) if the orchestrator itself is killed."""
    with contextlib.suppress(OSError):
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG


def _rss_mb(pid: int) -> float:
    """Resident memory of one process (0 once it has exited)."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a live process (0 once it has been reaped)."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    except (OSError, IndexError, ValueError):
        return 0.0
