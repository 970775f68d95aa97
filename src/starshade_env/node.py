"""Environment node: owns sim time and the lockstep. Publishes `/clock` and the truth for tick k,
waits for the allocator's tick-k `/gnc/thruster_cmd` (or a wall-clock timeout, then coasts and
reports), steps the truth model by 1 s, and goes on to tick k+1."""
from __future__ import annotations

import os
from collections import defaultdict, deque
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.srv import SetParametersAtomically
from rclpy.parameter import Parameter

from starshade_msgs_py import cdr, jsonio
from starshade_msgs_py.diagnostics import DiagMessage
from starshade_msgs_py.params import component_rng
from starshade_msgs_py.shell import NODE_SHELL_PARAMS
from starshade_msgs_py.topics import NODE_ENV
from starshade_msgs_py.types import Diagnostic, Level
from starshade_ros import messages as ros
from starshade_ros.node import GraphNode, run_node, wall_time

from .config import PARAMS, EnvConfig
from .environment import Environment


@dataclass
class _ScheduledSet:
    """The --set-at parameter sets of one node at one tick, on their way to it."""
    node: str
    updates: dict[str, Any]
    client: Any
    future: Any = None


class EnvironmentNode(GraphNode):
    """The environment node shell: sim time, the lockstep and the truth topics."""
    defer_inputs = False     # it starts the chain (see GraphNode)

    def __init__(self):
        super().__init__(NODE_ENV, (*PARAMS, *NODE_SHELL_PARAMS[NODE_ENV]))   # no live core parameter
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
        # tick -> node -> {key: value}: one atomic set per node and tick (as in-process)
        self.schedule: dict[int, dict[str, dict[str, Any]]] = defaultdict(dict)
        for tick, node, key, value in jsonio.loads(p['schedule.sets']):
            self.schedule[int(tick)].setdefault(node, {})[key] = value
        self._set_clients: dict[str, object] = {}
        self._held: tuple[int, list[_ScheduledSet]] | None = None     # a tick waiting for its sets
        self.hold_path = p['lockstep.hold_path']
        self._held_for: tuple[int, str, float] | None = None    # (tick, node, since): held by the orchestrator
        self._poll = self.wall_timer(0.01, self._tick_timer)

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
        if self._held_for is not None:
            self._release_hold(now)
            return
        if self._held is not None:
            k, pending = self._held
            if self._sets_answered(k, pending):
                self._held = None
                self._publish_tick(k)
            return
        if self._waiting_to_publish is not None and now >= self._waiting_to_publish[1]:
            k = self._waiting_to_publish[0]
            self._waiting_to_publish = None
            self._publish_tick(k)
            return
        if self._awaiting_command and now - self.t_published > self.timeout_s:
            # A command that still arrives for this tick is rejected as stale by its tick label
            # (cdr.thruster_cdr), so coasting never shifts later commands onto the wrong tick.
            self.timeouts += 1
            diags = [Diagnostic(self.core.t_ns, Level.ERROR, NODE_ENV, 'lockstep timeout: coasting without a burn',
                                {'tick': str(self.k), 'timeouts_total': str(self.timeouts)})]
            diags += self.core.step(None)
            self.publish_diagnostics(diags, diags[0].stamp_ns)
            self._advance()

    _waiting_to_publish: tuple[int, float] | None = None
    _awaiting_command = False

    def _hold_for_sets(self, k: int) -> bool:
        """Start the parameter sets scheduled for tick k; True if tick k must wait for answers.
        Every node has finished tick k−1 when tick k is due, so a set acknowledged before /clock
        k goes out is in force at tick k in every node: the same tick as in-process."""
        sets = self.schedule.pop(k, None)
        if not sets:
            return False
        pending = []
        for node, updates in sets.items():
            if node == self.get_name():
                reason = self.live.propose(updates)
                if reason is not None:
                    self.get_logger().error(f'scheduled set at tick {k} refused: {reason}')
                continue
            if node not in self._set_clients:
                self._set_clients[node] = self.create_client(SetParametersAtomically,
                                                             f'/{node}/set_parameters_atomically')
            pending.append(_ScheduledSet(node, updates, self._set_clients[node]))
        self._held = (k, pending)
        return bool(pending)

    def _sets_answered(self, k: int, pending: list[_ScheduledSet]) -> bool:
        """Send what can be sent (once the node's service is discovered); True when all answered."""
        for s in pending:
            if s.future is None and s.client.service_is_ready():
                s.future = s.client.call_async(SetParametersAtomically.Request(
                    parameters=[Parameter(key, value=value).to_parameter_msg() for key, value in s.updates.items()]))
        if not all(s.future is not None and s.future.done() for s in pending):
            return False
        for s in pending:
            result = s.future.result().result
            if not result.successful:
                self.get_logger().error(f'scheduled set of {s.node} at tick {k} refused: {result.reason}')
        return True

    def _hold_requested(self, k: int) -> bool:
        """Whether the orchestrator holds tick k (its hold file exists): it is restarting a node
        that must hear every tick. That node's next ready report (its old self reports no more
        once started) releases the hold; one stat call per tick costs ~1 µs."""
        if not self.hold_path or not os.path.exists(self.hold_path):
            return False
        with open(self.hold_path) as f:
            node = f.read().strip()
        self.ready.discard(node)
        self._held_for = (k, node, wall_time())
        self.get_logger().warning(f'lockstep held before tick {k}: waiting for {node} to be ready')
        return True

    def _release_hold(self, now: float) -> None:
        assert self._held_for is not None, 'called only while held'
        k, node, since = self._held_for
        if node not in self.ready or not self.links_matched():
            return
        self._held_for = None
        os.unlink(self.hold_path)
        t = self.core.t_ns
        self.publish_diagnostics([Diagnostic(t, Level.WARN, NODE_ENV, DiagMessage.LOCKSTEP_HELD,
                                             {'node': node, 'held_s': f'{now - since:.3f}', 'tick': str(k)})], t)
        self._publish_tick(k)

    def _publish_tick(self, k: int) -> None:
        if self._held_for is None and self._hold_requested(k):
            return
        if self._held is None and self._hold_for_sets(k):
            return
        self._held = None
        self.k = k
        truth = self.core.truth()
        t = truth.stamp_ns
        self.tick_handled(t)
        changes = self.apply_live(t)
        self.timeout_s = self.params['lockstep.timeout_s']
        epoch = self.epoch_ns
        self.pub('/clock').publish(cdr.clock_cdr(t, epoch))
        self.pub('/truth/telescope').publish(cdr.telescope_cdr(truth.telescope, epoch))
        self.pub('/truth/relative').publish(cdr.relative_cdr(truth.relative, epoch))
        self.pub('/truth/relative_accel').publish(cdr.accel_cdr(truth.relative_accel, epoch))
        self.pub('/truth/attitude').publish(cdr.attitude_cdr(truth.attitude, epoch))
        self.publish_diagnostics(changes, t)
        self.t_published = wall_time()
        self._awaiting_command = True
        self._try_advance()

    def _try_advance(self) -> None:
        while self._awaiting_command and self.commands:
            t = self.core.t_ns
            command = ros.thruster_from_msg(self.commands.popleft(), t, self.epoch_ns)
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

