"""Environment node: owns sim time and the lockstep. Publishes `/clock` and the truth for tick k,
waits for the allocator's tick-k `/gnc/thruster_cmd` (or a wall-clock timeout, then coasts and
reports), steps the truth model by 1 s, and goes on to tick k+1."""
from __future__ import annotations

from collections import deque

from starshade_msgs_py.diagnostics import DiagMessage
from starshade_msgs_py.params import component_rng
from starshade_msgs_py.shell import NODE_SHELL_PARAMS
from starshade_msgs_py.topics import NODE_ENV
from starshade_msgs_py.types import Diagnostic, Level
from starshade_ros import messages as ros
from starshade_ros.node import STEADY, GraphNode, run_node, wall_time

from .config import PARAMS, EnvConfig
from .environment import Environment


class EnvironmentNode(GraphNode):
    """The environment node shell: sim time, the lockstep and the truth topics."""
    defer_inputs = False     # it starts the chain (see GraphNode)

    def __init__(self):
        super().__init__(NODE_ENV, (*PARAMS, *NODE_SHELL_PARAMS[NODE_ENV]))
        p = self.params
        self.core = Environment(EnvConfig.from_params(p), component_rng(p['seed'], NODE_ENV))
        self.ticks = int(round(p['duration_s']))
        self.timeout_s = p['lockstep.timeout_s']
        self.realtime = p['realtime']
        self.expected = set(p['wait_for_nodes'])
        for topic in ('/clock', '/truth/telescope', '/truth/relative', '/truth/relative_accel', '/truth/attitude'):
            self.pub(topic)
        self.sub('/gnc/thruster_cmd', self._on_command)
        self.sub('/diagnostics', self._on_diagnostics)
        self.ready: set[str] = set()
        self.commands: deque = deque()
        self.k = -1                 # tick being waited on; -1 = not started
        self.t_published = 0.0
        self.t_start_wait = wall_time()
        self.t_run_start = 0.0
        self.timeouts = 0
        self.finished = False
        self.exit_code = 0
        self._finish_at: float | None = None
        self._poll = self.create_timer(0.01, self._tick_timer, clock=STEADY)

    # ----------------------------------------------------------------- inputs
    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if status.message == DiagMessage.READY:
                self.ready.add(status.name)

    def _on_command(self, msg) -> None:
        self.commands.append(msg)
        self._try_advance()

    # ----------------------------------------------------------------- lockstep
    def _tick_timer(self) -> None:
        now = wall_time()
        if self._finish_at is not None:
            if now >= self._finish_at:
                self.finished = True
            return
        if self.k < 0:
            if self.expected <= self.ready and self.links_matched():
                self.mark_started()
                self.t_run_start = now
                self._publish_tick(0)
            elif now - self.t_start_wait > self.params['lockstep.start_timeout_s']:
                missing = ', '.join(sorted(self.expected - self.ready)) or 'subscriptions'
                self.get_logger().error(f'graph not ready after {self.params["lockstep.start_timeout_s"]} s '
                                        f'(waiting for {missing})')
                self.exit_code = 1
                self._finish(now)
            return
        if self._waiting_to_publish is not None and now >= self._waiting_to_publish[1]:
            k = self._waiting_to_publish[0]
            self._waiting_to_publish = None
            self._publish_tick(k)
            return
        if self._awaiting_command and now - self.t_published > self.timeout_s:
            # A command that still arrives for this tick is rejected as stale by its tick label
            # (ros.thruster_msg), so coasting never shifts later commands onto the wrong tick.
            self.timeouts += 1
            diags = [Diagnostic(self.core.t_ns, Level.ERROR, NODE_ENV, 'lockstep timeout: coasting without a burn',
                                {'tick': str(self.k), 'timeouts_total': str(self.timeouts)})]
            diags += self.core.step(None)
            self.publish_diagnostics(diags, diags[0].stamp_ns)
            self._advance()

    _waiting_to_publish: tuple[int, float] | None = None
    _awaiting_command = False

    def _publish_tick(self, k: int) -> None:
        self.k = k
        truth = self.core.truth()
        t = truth.stamp_ns
        self.pub('/clock').publish(ros.clock_msg(t))
        self.pub('/truth/telescope').publish(ros.telescope_msg(truth.telescope))
        self.pub('/truth/relative').publish(ros.relative_msg(truth.relative))
        self.pub('/truth/relative_accel').publish(ros.accel_msg(truth.relative_accel))
        self.pub('/truth/attitude').publish(ros.attitude_msg(truth.attitude))
        self.t_published = wall_time()
        self._awaiting_command = True
        self._try_advance()

    def _try_advance(self) -> None:
        while self._awaiting_command and self.commands:
            t = self.core.t_ns
            command = ros.thruster_from_msg(self.commands.popleft(), t)
            # A malformed command (a rogue publisher's, or a faulty allocator's) does not stand
            # for the tick's command: report it and keep waiting; the timeout covers silence.
            rejection = self.core.check_command(command)
            if rejection is not None:
                self.publish_diagnostics([rejection], t)
                continue
            self.publish_diagnostics(self.core.step(command), t)
            self._advance()

    def _advance(self) -> None:
        self._awaiting_command = False
        k = self.k + 1
        if k >= self.ticks:
            t = self.core.t_ns
            self.publish_diagnostics([Diagnostic(t, Level.OK, NODE_ENV, DiagMessage.RUN_COMPLETE,
                                                 {'ticks': str(self.ticks), 'timeouts': str(self.timeouts)})], t)
            self._finish(wall_time())
        elif self.realtime:
            self._waiting_to_publish = (k, self.t_run_start + k * 1.0)
        else:
            self._publish_tick(k)

    def _finish(self, now: float) -> None:
        # Give DDS a moment to deliver the last messages before the process exits.
        self._finish_at = now + 0.5


def main(args: list[str] | None = None) -> int:
    """Command line entry point; returns the exit code."""
    return run_node(EnvironmentNode, args)


if __name__ == '__main__':
    raise SystemExit(main())

