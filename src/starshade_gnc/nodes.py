"""GNC node shells. Each waits for its tick's inputs (paired by stamp, or one message per sensor
per tick), converts them, calls its core and publishes exactly one output per tick."""
from __future__ import annotations

from collections import deque

import numpy as np

from starshade_msgs_py import cdr, jsonio
from starshade_msgs_py.plugins import load_plugin
from starshade_msgs_py.shell import NODE_SHELL_PARAMS
from starshade_msgs_py.stamps import TickSequence
from starshade_msgs_py.topics import NODE_ALLOCATOR, NODE_CONTROLLER, NODE_ESTIMATOR
from starshade_msgs_py.types import (
    NS_PER_S,
    DeltaVCommand,
    Diagnostic,
    Level,
    RangeMeasurement,
    ShearMeasurement,
    StateEstimate,
)
from starshade_ros import messages as ros
from starshade_ros.node import GraphNode, run_node, wall_time

from .config import (
    ALLOCATOR_PARAMS,
    CONTROLLER_PARAMS,
    ESTIMATOR_PARAMS,
    AllocatorConfig,
    ControllerConfig,
    EstimatorConfig,
)
from .estimator import TAG_IN_THE_FUTURE

Sample = ShearMeasurement | RangeMeasurement


class StampedInbox:
    """Messages of one topic kept by header stamp (sim time: `epoch_ns` is the ROS time of the
    scenario epoch), so that a message stamped far in the future (a rogue or faulty publisher)
    never blocks the tick being waited for. Holds at most `limit` stamps, dropping the
    farthest-future ones first."""

    def __init__(self, epoch_ns: int, limit: int = 64):
        self._by_stamp: dict[int, object] = {}
        self._epoch_ns = epoch_ns
        self._limit = limit

    def put(self, msg) -> None:
        """Queue a message for its tick."""
        self._by_stamp[ros.stamp_ns(msg, self._epoch_ns)] = msg
        while len(self._by_stamp) > self._limit:
            del self._by_stamp[max(self._by_stamp)]

    def take(self, stamp_ns: int):
        """The message stamped `stamp_ns` (or None); older ones are dropped, newer ones kept."""
        for old in [t for t in self._by_stamp if t < stamp_ns]:
            del self._by_stamp[old]
        return self._by_stamp.pop(stamp_ns, None)

    def stamps(self) -> list[int]:
        """The stamps (ns) of the queued messages, oldest first."""
        return sorted(self._by_stamp)


def _take_pair(a: StampedInbox, b: StampedInbox):
    """The oldest pair of messages with equal stamps in both inboxes, or None."""
    common = sorted(set(a.stamps()) & set(b.stamps()))
    if not common:
        return None
    return a.take(common[0]), b.take(common[0])


class EstimatorNode(GraphNode):
    """Tick k = a /clock message; it is processed once the controller's tick k−1 command is in
    and each sensor's message of the tick arrived, or when `input_timeout_s` has passed: then it
    estimates without what is missing and reports it.

    A sensor's message of the tick is its no-sample marker or a sample the filter would take
    (`Estimator.screen`); a message the filter would reject (a rogue or faulty one) never stands
    for it, so it cannot complete a tick before the real sample arrives. Rejected messages are
    given to the core after the tick's own samples, one call each (a rejected sample leaves the
    filter untouched), so the filter sees exactly the calls of the in-process loop."""

    def __init__(self):
        super().__init__(NODE_ESTIMATOR, (*ESTIMATOR_PARAMS, *NODE_SHELL_PARAMS[NODE_ESTIMATOR]),
                         EstimatorConfig.from_params)
        self.core = load_plugin(NODE_ESTIMATOR, self.params['plugin'])(EstimatorConfig.from_params(self.params))
        p = self.params
        # The burn the restored estimate does not include yet goes with the first tick's step
        # (Estimator.restore: the caller gives it again).
        self.restored_burn: DeltaVCommand | None = None
        if p['restore.stamp_ns'] >= 0:      # restarted after a crash: resume from the last estimate
            estimate = StateEstimate(p['restore.stamp_ns'], np.array(p['restore.position_m']),
                                     np.array(p['restore.velocity_mps']), np.array(p['restore.acceleration_mps2']),
                                     np.array(p['restore.covariance']).reshape(9, 9))
            if p['restore.state']:
                self.core.restore(estimate, jsonio.loads(p['restore.state']))
            else:
                self.core.restore(estimate)
            if p['restore.burn_stamp_ns'] >= 0:
                self.restored_burn = DeltaVCommand(p['restore.burn_stamp_ns'], np.array(p['restore.burn_delta_v_mps']))
        self.pub('/gnc/estimate')
        self.pub('/gnc/accel_estimate')
        self.clocks: deque = deque()
        self.ticks = TickSequence(p['restore.stamp_ns'])
        self.shear: deque = deque()
        self.range: deque = deque()
        self.commands = StampedInbox(self.epoch_ns)
        self.sub('/clock', self._on_clock)
        self.sub('/sensors/shear', lambda m: self._push(self.shear, m))
        self.sub('/sensors/range', lambda m: self._push(self.range, m))
        # Open at once: the controller, a consumer of our estimates, waits for this subscription
        # before opening its own inputs, and a command alone never makes us publish.
        self.sub('/gnc/delta_v_cmd', self._on_command, defer=False)
        self.first_tick = True
        self.wall_timer(0.01, self._process)

    def _on_clock(self, msg) -> None:
        t_ns = ros.from_time(msg.clock, self.epoch_ns)
        problem = self.ticks.problem(t_ns)
        if problem is not None:
            # Sim time comes from the environment's ticks only: a foreign /clock is reported and
            # changes nothing (rclpy's own use_sim_time clock is not used by this node).
            self.publish_diagnostics([Diagnostic(self.ticks.last_ns or 0, Level.WARN, NODE_ESTIMATOR,
                                                 f'rejected /clock: {problem}',
                                                 {'topic': '/clock', 'reason': problem, 'stamp_ns': str(t_ns)})],
                                     self.ticks.last_ns or 0)
            return
        self.mark_started()
        self.clocks.append((t_ns, wall_time()))
        self._process()

    def _push(self, queue: deque, msg) -> None:
        queue.append(msg)
        self._process()

    def _on_command(self, msg) -> None:
        self.commands.put(msg)
        self._process()

    def _convert(self, queue: deque):
        return ros.shear_from_msg if queue is self.shear else ros.range_from_msg

    def _for_a_later_tick(self, queue: deque, msg, t_ns: int) -> bool:
        """Whether `msg` is a sensor's message of the next tick rather than of tick t_ns: it can
        arrive first when the rest of the graph moved on before this node finished the tick (a
        rogue Δv that won the allocator's pairing, a lockstep timeout). It then waits for its
        tick instead of being rejected as "time tag in the future" at this one; a message
        stamped beyond the next tick is judged now."""
        if not ros.measurement_frame_ok(msg):
            return False
        stamp = ros.stamp_ns(msg, self.epoch_ns)
        if ros.is_no_sample(msg):
            return t_ns < stamp <= t_ns + NS_PER_S
        sample = self._convert(queue)(msg, self.epoch_ns)
        return (self.core.screen(t_ns, sample) == TAG_IN_THE_FUTURE
                and self.core.screen(t_ns + NS_PER_S, sample) != TAG_IN_THE_FUTURE)

    def _take_tick(self, queue: deque, t_ns: int) -> list:
        """The queued messages of tick t_ns (and earlier); those of the next tick stay queued."""
        now: list = []
        later: list = []
        for m in queue:
            (later if self._for_a_later_tick(queue, m, t_ns) else now).append(m)
        queue.clear()
        queue.extend(later)
        return now

    def _measurements(self, msgs: list, topic: str, convert, t_ns: int, diags: list):
        out = []
        for msg in msgs:
            if not ros.measurement_frame_ok(msg):
                diags.append(Diagnostic(t_ns, Level.WARN, NODE_ESTIMATOR,
                                        f'rejected {topic}: frame {msg.header.frame_id!r} is not "formation"',
                                        {'topic': topic, 'reason': 'wrong frame'}))
                continue
            m = convert(msg, self.epoch_ns)
            if m is not None:
                out.append(m)
        return out

    def _has_sample(self, queue: deque, t_ns: int) -> bool:
        """Whether `queue` holds a message that can stand for its sensor's message of tick t_ns."""
        for msg in queue:
            # a sample of the next tick fails the screen as "in the future"; its marker needs the check
            if ros.is_no_sample(msg):
                if not self._for_a_later_tick(queue, msg, t_ns):
                    return True
            elif ros.measurement_frame_ok(msg):
                sample = self._convert(queue)(msg, self.epoch_ns)
                if self.core.screen(t_ns, sample) is None:
                    return True
        return False

    def _split(self, samples: list[Sample], t_ns: int) -> tuple[list[Sample], list[Sample]]:
        """(samples the filter would take, in tag order, one per tag; the others)."""
        good: list[Sample] = []
        bad: list[Sample] = []
        for m in sorted(samples, key=lambda m: m.stamp_ns):
            if self.core.screen(t_ns, m) is None and not (good and good[-1].stamp_ns == m.stamp_ns):
                good.append(m)
            else:
                bad.append(m)
        return good, bad

    def _process(self) -> None:
        while self.clocks:
            t_ns, arrived = self.clocks[0]
            previous_tick = t_ns - NS_PER_S
            have_command = previous_tick in self.commands.stamps()
            complete = (self._has_sample(self.shear, t_ns) and self._has_sample(self.range, t_ns)
                        and (have_command or self.first_tick))
            timed_out = wall_time() - arrived >= self.params['input_timeout_s']
            if not complete and not timed_out:
                return
            msg = self.commands.take(previous_tick)
            command = ros.delta_v_from_msg(msg, self.epoch_ns) if msg is not None else self.restored_burn
            self.restored_burn = None
            self.clocks.popleft()
            diags: list[Diagnostic] = self.apply_live(t_ns)
            if command is None and not self.first_tick:
                # The controller is dead or restarting: a burn it commanded may go unmodelled;
                # the measurements (and, if need be, the gate's reset) correct the estimate.
                diags.append(Diagnostic(t_ns, Level.WARN, NODE_ESTIMATOR,
                                        'no /gnc/delta_v_cmd message this tick',
                                        {'topic': '/gnc/delta_v_cmd', 'reason': 'input timeout'}))
            self.first_tick = False
            self.tick_handled(t_ns)
            shear_msgs, range_msgs = self._take_tick(self.shear, t_ns), self._take_tick(self.range, t_ns)
            for msgs, topic in ((shear_msgs, '/sensors/shear'), (range_msgs, '/sensors/range')):
                if not msgs:
                    diags.append(Diagnostic(t_ns, Level.WARN, NODE_ESTIMATOR, f'no {topic} message this tick',
                                            {'topic': topic, 'reason': 'input timeout'}))
            shears, bad_shears = self._split(self._measurements(shear_msgs, '/sensors/shear', ros.shear_from_msg,
                                                                t_ns, diags), t_ns)
            ranges, bad_ranges = self._split(self._measurements(range_msgs, '/sensors/range', ros.range_from_msg,
                                                                t_ns, diags), t_ns)
            # Late samples of earlier ticks first; the tick's burn goes with the last call.
            while len(shears) > 1 or len(ranges) > 1:
                late = self.core.step(t_ns, shears.pop(0) if len(shears) > 1 else None,
                                      ranges.pop(0) if len(ranges) > 1 else None, None)
                diags += late.diagnostics
            step = self.core.step(t_ns, shears[0] if shears else None, ranges[0] if ranges else None, command)
            estimate = step.estimate
            diags += step.diagnostics
            for bad in bad_shears:      # rejected with their reasons; the estimate stands
                diags += self.core.step(t_ns, bad, None, None).diagnostics
            for bad in bad_ranges:
                diags += self.core.step(t_ns, None, bad, None).diagnostics
            odom, accel = cdr.estimate_cdrs(estimate, self.epoch_ns)
            self.pub('/gnc/estimate').publish(odom)
            self.pub('/gnc/accel_estimate').publish(accel)
            self.publish_diagnostics(diags, t_ns)


class ControllerNode(GraphNode):
    """The controller node shell: /gnc/estimate + /gnc/accel_estimate in, /gnc/delta_v_cmd out."""
    def __init__(self):
        super().__init__(NODE_CONTROLLER, (*CONTROLLER_PARAMS, *NODE_SHELL_PARAMS[NODE_CONTROLLER]),
                         ControllerConfig.from_params)
        self.core = load_plugin(NODE_CONTROLLER, self.params['plugin'])(ControllerConfig.from_params(self.params))
        if self.params['restore.state']:    # restarted after a crash (a plugin may keep no state)
            restore = getattr(self.core, 'restore', None)
            if restore is not None:
                restore(jsonio.loads(self.params['restore.state']))
        self.pub('/gnc/delta_v_cmd')
        self.odom = StampedInbox(self.epoch_ns)
        self.accel = StampedInbox(self.epoch_ns)
        self.sub('/gnc/estimate', lambda m: self._push(self.odom, m))
        self.sub('/gnc/accel_estimate', lambda m: self._push(self.accel, m))

    def _push(self, inbox: StampedInbox, msg) -> None:
        self.mark_started()
        inbox.put(msg)
        while (pair := _take_pair(self.odom, self.accel)) is not None:
            estimate = ros.estimate_from_msgs(pair[0], pair[1], self.epoch_ns)
            changes = self.apply_live(estimate.stamp_ns)
            step = self.core.step(estimate)     # the reason travels in its 'burn' diagnostic
            self.tick_handled(estimate.stamp_ns)
            self.pub('/gnc/delta_v_cmd').publish(cdr.delta_v_cdr(step.command, self.epoch_ns))
            self.publish_diagnostics(changes + step.diagnostics, estimate.stamp_ns)


class AllocatorNode(GraphNode):
    """The allocator node shell: /gnc/delta_v_cmd + /sensors/attitude in, /gnc/thruster_cmd out."""
    def __init__(self):
        super().__init__(NODE_ALLOCATOR, (*ALLOCATOR_PARAMS, *NODE_SHELL_PARAMS[NODE_ALLOCATOR]),
                         AllocatorConfig.from_params)
        self.core = load_plugin(NODE_ALLOCATOR, self.params['plugin'])(AllocatorConfig.from_params(self.params))
        self.pub('/gnc/thruster_cmd')
        self.commands = StampedInbox(self.epoch_ns)
        self.attitudes = StampedInbox(self.epoch_ns)
        self.sub('/gnc/delta_v_cmd', lambda m: self._push(self.commands, m))
        self.sub('/sensors/attitude', lambda m: self._push(self.attitudes, m))

    def _push(self, inbox: StampedInbox, msg) -> None:
        self.mark_started()
        inbox.put(msg)
        while (pair := _take_pair(self.commands, self.attitudes)) is not None:
            command = ros.delta_v_from_msg(pair[0], self.epoch_ns)
            changes = self.apply_live(command.stamp_ns)
            step = self.core.step(command, ros.attitude_from_msg(pair[1], self.epoch_ns))
            self.tick_handled(command.stamp_ns)
            self.pub('/gnc/thruster_cmd').publish(cdr.thruster_cdr(step.thrusters, self.epoch_ns))
            self.publish_diagnostics(changes + step.diagnostics, command.stamp_ns)


def estimator_main(args=None) -> int:
    """Entry point of the estimator node (console script starshade-estimator-node)."""
    return run_node(EstimatorNode, args)


def controller_main(args=None) -> int:
    """Entry point of the controller node (console script starshade-controller-node)."""
    return run_node(ControllerNode, args)


def allocator_main(args=None) -> int:
    """Entry point of the allocator node (console script starshade-allocator-node)."""
    return run_node(AllocatorNode, args)
