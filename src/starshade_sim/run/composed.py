"""A composed DDS run (`run_formation.py --composed`): every node of the graph and the recorder as
rclpy nodes of this one process, on one executor — the ROS 2 composition pattern. They are the
same node classes the process-per-node graph starts, with the same parameters, talking over the
same DDS topics (delivered inside the process by the DDS participant they share), so `ros2 topic
echo` and `topic_echo.py` see every message, the recorder serves Foxglove from this process
(`--foxglove`) as it does from its own in a process-per-node run, and the bag, the summary and the
trajectory are those of the other two modes.

Nothing in a node blocks: the environment publishes tick k+1 from the callback that took the
allocator's tick-k command, and every node waits for its inputs by keeping them until they are
complete, so one single-threaded executor runs the whole lockstep. There is no crash restart: a
node that raises ends the run (process-per-node runs restart a crashed node)."""
from __future__ import annotations

import importlib
import os
import resource
import time
import traceback
from pathlib import Path
from typing import Any

from starshade_msgs_py.stamps import ns_to_s
from starshade_msgs_py.topics import NODE_ENV, NODE_RECORDER
from starshade_sim.run.graph import NODE_CODE, DomainBusy, GraphRun, Interrupted, StopRequest

SUPERVISOR_PERIOD_S = 0.1   # wall clock: how often the run is checked for its end, a stop, progress
RECORDER_WAIT_S = 30.0      # after the environment ended the run, as GraphRun waits for the recorder
LOG_NAME = 'composed'       # logs/composed.log: the process's node logs and any traceback


class ComposedRun(GraphRun):
    """One run with every node in this process (see the module docstring). Same interface as
    `GraphRun`: `run()` returns (the recorder's statistics, completed, interrupted) and leaves
    the reason of a run that did not complete in `end_reason`.

    Parameters
    ----------
    setup, out, bag_path, storage, realtime, domain, foxglove_port
        As for `GraphRun`.
    executor : {'events', 'single'}
        rclpy's `EventsExecutor` (the default, as every node of a process-per-node run) or its
        `SingleThreadedExecutor`.
    """

    def __init__(self, *args: Any, executor: str = 'events', **kwargs: Any):
        super().__init__(*args, **kwargs)
        if executor not in ('events', 'single'):
            raise ValueError(f'executor {executor!r}: expected events or single')
        self.executor_kind = executor
        self.nodes: dict[str, Any] = {}

    def run(self, progress=None, stop: StopRequest | None = None) -> tuple[dict, bool, bool]:
        """Returns the recorder's statistics, whether the run completed and whether it was
        interrupted (`stop`, set by the caller's signal handler, is polled every 0.1 s)."""
        # rclpy is imported here, not at the top, so that importing this module needs no ROS.
        import rclpy  # noqa: PLC0415
        from rclpy.clock import Clock, ClockType  # noqa: PLC0415
        from rclpy.executors import SingleThreadedExecutor  # noqa: PLC0415
        from rclpy.experimental import EventsExecutor  # noqa: PLC0415
        from rclpy.signals import SignalHandlerOptions  # noqa: PLC0415
        from rclpy.task import Future  # noqa: PLC0415

        stop = stop or StopRequest()
        completed = interrupted = False
        wall0 = time.perf_counter()
        cpu0 = time.process_time()
        log = self.logs / f'{LOG_NAME}.log'
        # The nodes log to a file of this run, not to the terminal (the progress bar's), as the
        # nodes of a process-per-node run log to their own files.
        saved_log_dir = os.environ.get('ROS_LOG_DIR')
        os.environ['ROS_LOG_DIR'] = str(self.logs)
        try:
            rclpy.init(args=['--ros-args', '--params-file', str(self.params_file), '--disable-stdout-logs'],
                       domain_id=self.domain, signal_handler_options=SignalHandlerOptions.NO)
        finally:
            if saved_log_dir is None:
                del os.environ['ROS_LOG_DIR']
            else:
                os.environ['ROS_LOG_DIR'] = saved_log_dir
        # A name of its own, as GraphRun's monitor: the domain check tells its endpoints from others'.
        supervisor = rclpy.create_node(f'run_formation_monitor_{os.getpid()}')
        executor = EventsExecutor() if self.executor_kind == 'events' else SingleThreadedExecutor()
        executor.add_node(supervisor)
        try:
            stop.check()
            busy = self._domain_in_use(supervisor, executor)
            if busy:
                raise DomainBusy(f'{busy}; use another --domain-id')
            for name, (module, _, cls) in NODE_CODE.items():    # in the process-per-node start order
                self.nodes[name] = getattr(importlib.import_module(module), cls)()
                executor.add_node(self.nodes[name])
            wall0 = time.perf_counter()
            self._env_seen_wall = wall0     # the environment node is up: its start timeout runs
            done = Future()
            ended_at: list[float] = []

            def supervise() -> None:
                now = time.perf_counter()
                self._follow(now)
                if progress:
                    progress.update(self.sim_time_s, self.lateral_m)
                env, recorder = self.nodes[NODE_ENV], self.nodes[NODE_RECORDER]
                if stop.signum is not None:
                    done.set_result(None)
                elif env.finished:
                    if not ended_at:
                        ended_at.append(now)
                    if recorder.finished or now - ended_at[0] > RECORDER_WAIT_S:
                        done.set_result(None)
                elif (stalled := self._stalled(now, wall0)) is not None:
                    self.end_reason = stalled
                    done.set_result(None)

            steady = Clock(clock_type=ClockType.STEADY_TIME)     # held: its timer needs it alive
            timer = supervisor.create_timer(SUPERVISOR_PERIOD_S, supervise, clock=steady)
            try:
                # Not spin_until_future_complete: the EventsExecutor of the pip wheels (rclpy 7.1)
                # can spin there without running any callback again.
                while not done.done():
                    executor.spin_once(timeout_sec=SUPERVISOR_PERIOD_S)
            except Exception as e:     # a node's callback raised: no restart in one process
                self.end_reason = (f'{type(e).__name__} in a node callback at sim time {self.sim_time_s:.0f} s '
                                   f'(composed run: no crash restart); see {log}')
                with open(log, 'a') as f:
                    f.write(traceback.format_exc())
            timer.cancel()
            stop.check()
            env = self.nodes[NODE_ENV]
            if self.end_reason is None:
                completed = env.finished and env.exit_code == 0
                if not completed:
                    self.end_reason = (f'the environment ended with code {env.exit_code} at sim time '
                                       f'{self.sim_time_s:.0f} s; see {log}')
        except Interrupted as e:
            interrupted = True
            self.end_reason = f'interrupted by {e} at sim time {self.sim_time_s:.0f} s'
        finally:
            wall = time.perf_counter() - wall0
            self.peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
            self._close_nodes(supervisor, executor)
            rclpy.try_shutdown()
            self._collect_logs(log)
        stats, completed = self._run_statistics(wall0, wall, completed, 'composed',
                                                {LOG_NAME: time.process_time() - cpu0})
        return stats, completed, interrupted

    def _follow(self, now: float) -> None:
        """Progress and stall bookkeeping from the recorder's own view of the run (what GraphRun's
        monitor learns from its subscriptions)."""
        recorder = self.nodes.get(NODE_RECORDER)
        if recorder is None or recorder.ticks.last_ns is None:
            return
        t_s = ns_to_s(recorder.t_ns)
        if self._first_tick_wall is None:
            self._first_tick_wall = now
        if t_s > self.sim_time_s or self._last_tick_wall == 0.0:
            self._last_tick_wall = now
        self.sim_time_s = t_s
        self.lateral_m = recorder.stats.last_lateral_m

    def _close_nodes(self, supervisor, executor) -> None:
        """Close the recorder's bag (also of an interrupted run), then tear every node down."""
        for node in self.nodes.values():
            closer = getattr(node, 'close', None)
            if closer is not None:
                closer()
        executor.shutdown()
        for node in (*self.nodes.values(), supervisor):
            node.destroy_node()

    def _collect_logs(self, log: Path) -> None:
        """Append the log file rcl wrote (named after the executable and the PID) to logs/composed.log."""
        for path in sorted(self.logs.glob(f'*_{os.getpid()}_*.log')):
            with open(log, 'a') as f:
                f.write(path.read_text(errors='replace'))
            path.unlink()
