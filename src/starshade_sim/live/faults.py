"""Rogue messages for fault injection (scripts/inject_fault.py and tests/reliability share them).

Measurement faults (`/sensors/shear`, `/sensors/range`) start from a real message of the topic
(`template`, e.g. the last one seen) so that only the injected defect differs; command faults
(`/gnc/delta_v_cmd`, `/gnc/thruster_cmd`) are built from scratch. `tick_ns` is the sim time the
rogue message claims to belong to (the latest `/clock`), `epoch_ns` the ROS time of the run's
scenario epoch (the stamps on the wire are ROS time, as the graph's are).

`RoguePublisher` is a small rclpy node in a private context on one ROS domain: it asks the
environment node for its `epoch_ros_ns` parameter (as `ros2 param get` would), follows
`/clock`, keeps the last real message of the target topic, and publishes one rogue message per
`every` ticks from `start_tick` on, cycling through the requested kinds.
"""
from __future__ import annotations

import copy
import math
import random
import time
from dataclasses import dataclass, field
from typing import Any

import rclpy
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseWithCovarianceStamped, Vector3Stamped
from rcl_interfaces.srv import GetParameters
from rclpy.executors import SingleThreadedExecutor
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from starshade_msgs_py.stamps import NS_PER_S, s_to_ns
from starshade_msgs_py.topics import FRAME_FORMATION, NODE_ENV, NODE_FAULT_INJECTOR
from starshade_ros.messages import from_time, stamp_ns, to_time
from starshade_ros.node import RELIABLE

MEASUREMENT_TOPICS = ('/sensors/shear', '/sensors/range')
DELTA_V_TOPIC = '/gnc/delta_v_cmd'
THRUSTER_TOPIC = '/gnc/thruster_cmd'

MEASUREMENT_KINDS = ('nan', 'inf', 'neg_inf', 'huge', 'wrong_frame', 'future', 'past', 'duplicate')
DELTA_V_KINDS = ('nan', 'inf', 'huge', 'future')
THRUSTER_KINDS = ('nan', 'inf', 'negative', 'huge', 'wrong_length')
KINDS = {**{t: MEASUREMENT_KINDS for t in MEASUREMENT_TOPICS}, DELTA_V_TOPIC: DELTA_V_KINDS,
         THRUSTER_TOPIC: THRUSTER_KINDS}

HUGE = 1e30
FAR_FUTURE_S = 1e6          # 'future': tag this far after the tick
FAR_PAST_S = 1e4            # 'past': tag this far before the tick (clipped at sim time 0)
WRONG_FRAME = 'icrf'

# What the estimator's diagnostics say for each measurement fault (the 'reason' value).
MEASUREMENT_REASON = {'nan': 'non-finite', 'inf': 'non-finite', 'neg_inf': 'non-finite', 'huge': 'absurd value',
                      'wrong_frame': 'wrong frame', 'future': 'time tag in the future', 'past': 'stale time tag',
                      'duplicate': 'duplicate time tag'}


class FaultError(ValueError):
    """A fault cannot be built or injected as asked."""
    pass


def _time(t_ns: int, epoch_ns: int) -> Time:
    """A stamp clipped at sim time 0 (a 'past' tag cannot precede the run)."""
    return to_time(max(int(t_ns), 0), epoch_ns)


def default_measurement(topic: str, tick_ns: int, epoch_ns: int):
    """A plausible sample of `topic` at `tick_ns` (used when no real message has been seen)."""
    m = PoseWithCovarianceStamped()
    m.header.stamp = _time(tick_ns, epoch_ns)
    m.header.frame_id = FRAME_FORMATION
    m.pose.pose.orientation.w = 1.0
    cov = [0.0] * 36
    if topic == '/sensors/shear':
        cov[0] = cov[7] = 0.01 ** 2
    else:
        m.pose.pose.position.z = 38.8e6
        cov[14] = 100.0 ** 2
    m.pose.covariance = cov
    return m


def measurement_fault(kind: str, topic: str, tick_ns: int, epoch_ns: int, template=None):
    """A rogue PoseWithCovarianceStamped for `topic`. `duplicate` needs `template` (a real sample):
    it is republished unchanged; every other kind is the template re-stamped at `tick_ns` with
    one defect."""
    if topic not in MEASUREMENT_TOPICS:
        raise FaultError(f'{topic}: not a measurement topic ({", ".join(MEASUREMENT_TOPICS)})')
    if kind not in MEASUREMENT_KINDS:
        raise FaultError(f'--kind {kind}: not a fault of {topic} ({", ".join(MEASUREMENT_KINDS)})')
    if kind == 'duplicate':
        if template is None:
            raise FaultError('duplicate needs a real message of the topic to repeat')
        return copy.deepcopy(template)
    m = copy.deepcopy(template) if template is not None else default_measurement(topic, tick_ns, epoch_ns)
    m.header.stamp = _time(tick_ns, epoch_ns)
    shear = topic == '/sensors/shear'
    value = {'nan': math.nan, 'inf': math.inf, 'neg_inf': -math.inf, 'huge': HUGE}.get(kind)
    if value is not None:
        if shear:
            m.pose.pose.position.x = value
            m.pose.pose.position.y = value
        else:
            m.pose.pose.position.z = value
    elif kind == 'wrong_frame':
        m.header.frame_id = WRONG_FRAME
    elif kind == 'future':
        m.header.stamp = _time(tick_ns + s_to_ns(FAR_FUTURE_S), epoch_ns)
    elif kind == 'past':
        m.header.stamp = _time(tick_ns - s_to_ns(FAR_PAST_S), epoch_ns)
    return m


def delta_v_fault(kind: str, tick_ns: int, epoch_ns: int):
    """A rogue Vector3Stamped Δv command stamped `tick_ns` ('future': 1e6 s later, finite small Δv)."""
    if kind not in DELTA_V_KINDS:
        raise FaultError(f'--kind {kind}: not a fault of {DELTA_V_TOPIC} ({", ".join(DELTA_V_KINDS)})')
    m = Vector3Stamped()
    m.header.frame_id = FRAME_FORMATION
    m.header.stamp = _time(tick_ns + (s_to_ns(FAR_FUTURE_S) if kind == 'future' else 0), epoch_ns)
    v = {'nan': math.nan, 'inf': math.inf, 'huge': HUGE, 'future': 0.001}[kind]
    m.vector.x, m.vector.y, m.vector.z = v, v, v
    return m


def thruster_fault(kind: str, n_thrusters: int = 16):
    """A rogue Float64MultiArray of on-times (s); only index 0 is bad, except `wrong_length`."""
    if kind not in THRUSTER_KINDS:
        raise FaultError(f'--kind {kind}: not a fault of {THRUSTER_TOPIC} ({", ".join(THRUSTER_KINDS)})')
    data = [0.0] * n_thrusters
    if kind == 'wrong_length':
        data = [0.1] * (n_thrusters - 3)
    else:
        data[0] = {'nan': math.nan, 'inf': math.inf, 'negative': -0.5, 'huge': HUGE}[kind]
    m = Float64MultiArray()
    m.layout.dim = [MultiArrayDimension(label='thruster', size=len(data), stride=len(data))]
    m.data = data
    return m


def build(topic: str, kind: str, tick_ns: int, epoch_ns: int, template=None):
    """The rogue message of `kind` for `topic` at `tick_ns` (`template`: a real message to copy)."""
    if topic in MEASUREMENT_TOPICS:
        return measurement_fault(kind, topic, tick_ns, epoch_ns, template)
    if topic == DELTA_V_TOPIC:
        return delta_v_fault(kind, tick_ns, epoch_ns)
    if topic == THRUSTER_TOPIC:
        return thruster_fault(kind)
    raise FaultError(f'--topic {topic}: cannot inject on it (one of {", ".join(KINDS)})')


def message_type(topic: str):
    """The message class published on `topic`."""
    return {DELTA_V_TOPIC: Vector3Stamped, THRUSTER_TOPIC: Float64MultiArray}.get(topic, PoseWithCovarianceStamped)


def check_kinds(topic: str, kinds: list[str]) -> None:
    """Raise FaultError unless every kind is a fault of `topic`."""
    if topic not in KINDS:
        raise FaultError(f'--topic {topic}: cannot inject on it (one of {", ".join(KINDS)})')
    bad = [k for k in kinds if k not in KINDS[topic]]
    if bad:
        raise FaultError(f'--kind {bad[0]}: not a fault of {topic} ({", ".join(KINDS[topic])})')


@dataclass
class Injection:
    """One rogue message sent: the tick, the fault kind and the stamp it carried."""
    tick_ns: int
    kind: str
    stamp_ns: int | None = None       # stamp of the rogue message (measurements and Δv)


@dataclass
class RoguePublisher:
    """Publishes rogue messages on `topic` into a running graph on `domain_id`."""
    topic: str
    kinds: list[str]
    count: int = 1                  # messages per kind
    start_tick: int = 30
    every: int = 5                  # ticks between rogue messages (their mean, with `seed`)
    domain_id: int = 0
    seed: int | None = None         # random gaps: uniform in 1 .. 2·every − 1 ticks, drawn from this seed
    sent: list[Injection] = field(default_factory=list)

    def run(self, wait_s: float = 120.0, min_subscribers: int = 1) -> list[Injection]:
        """Block until every rogue message is out (or `wait_s` without a usable clock: FaultError)."""
        check_kinds(self.topic, self.kinds)
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=self.domain_id)
        node = rclpy.create_node(NODE_FAULT_INJECTOR, context=ctx, enable_rosout=False, start_parameter_services=False)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        cls = message_type(self.topic)
        # The run's epoch first: until a run's environment answers, the injector has no endpoint on
        # the contract's topics, so it may be started before the run without failing its domain check.
        listener = _Listener(_run_epoch(node, executor, time.monotonic() + wait_s, self.domain_id))
        pub = node.create_publisher(cls, self.topic, RELIABLE)
        node.create_subscription(Clock, '/clock', listener.on_clock, RELIABLE)
        if self.topic in MEASUREMENT_TOPICS:
            node.create_subscription(cls, self.topic, listener.on_real, RELIABLE)
        try:
            self._inject(executor, pub, listener, wait_s, min_subscribers)
            # let reliable delivery finish before the participant goes away
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
        finally:
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=ctx)
        return self.sent

    def _inject(self, executor: Any, pub: Any, listener: _Listener, wait_s: float, min_subscribers: int) -> None:
        """Publish the plan, one rogue message every `every` ticks from `start_tick` on."""
        plan = [k for _ in range(self.count) for k in self.kinds]
        deadline = time.monotonic() + wait_s
        gaps = random.Random(self.seed) if self.seed is not None else None
        next_tick = self.start_tick
        last_tick = None
        while plan:
            executor.spin_once(timeout_sec=0.01)
            t = listener.tick_ns
            if t is None or pub.get_subscription_count() < min_subscribers:
                if time.monotonic() > deadline:
                    raise FaultError(f'no /clock with {min_subscribers} subscriber(s) of {self.topic} '
                                     f'on ROS domain {self.domain_id} within {wait_s:.0f} s: is a run going?')
                continue
            if last_tick is not None and t < last_tick:
                break            # clock went backwards: a new run; stop
            last_tick = t
            tick = t // NS_PER_S
            if tick < next_tick:
                continue
            kind = plan[0]
            if kind == 'duplicate' and listener.template is None:
                continue
            msg = build(self.topic, kind, t, listener.epoch_ns, listener.template)
            if self.topic in MEASUREMENT_TOPICS:
                listener.ours.add(listener.signature(msg))
            pub.publish(msg)
            plan.pop(0)
            stamp = stamp_ns(msg, listener.epoch_ns) if hasattr(msg, 'header') else None
            self.sent.append(Injection(t, kind, stamp))
            next_tick = tick + (gaps.randint(1, 2 * self.every - 1) if gaps else self.every)


def _run_epoch(node: Any, executor: Any, deadline: float, domain_id: int) -> int:
    """The environment node's `epoch_ros_ns` parameter (the ROS time of the run's sim time 0);
    FaultError if the run does not take the injector's messages (`accept_fault_injector` off: every
    one would be rejected as a foreign publisher's)."""
    client = node.create_client(GetParameters, f'/{NODE_ENV}/get_parameters')
    while not client.service_is_ready():
        executor.spin_once(timeout_sec=0.05)
        if time.monotonic() > deadline:
            raise FaultError(f'no {NODE_ENV} node on ROS domain {domain_id}: is a run going?')
    future = client.call_async(GetParameters.Request(names=['epoch_ros_ns', 'accept_fault_injector']))
    while not future.done():
        executor.spin_once(timeout_sec=0.05)
        if time.monotonic() > deadline:
            raise FaultError(f'{NODE_ENV} did not answer for its epoch_ros_ns parameter')
    epoch, accepted = future.result().values
    if not accepted.bool_value:
        raise FaultError(f'the run on ROS domain {domain_id} rejects the fault injector as a foreign '
                         'publisher: start it with --set /**.accept_fault_injector=true')
    return int(epoch.integer_value)


class _Listener:
    """What the injector hears: the latest tick (sim time), and a real sample to copy for 'duplicate'."""

    def __init__(self, epoch_ns: int) -> None:
        self.epoch_ns = epoch_ns
        self.tick_ns: int | None = None
        self.template: Any = None
        self.ours: set[tuple[Any, ...]] = set()   # our own rogue messages come back on our subscription

    def signature(self, msg: Any) -> tuple[Any, ...]:
        """What tells one measurement message from another: stamp, frame, values."""
        p = msg.pose.pose.position
        return (stamp_ns(msg, self.epoch_ns), msg.header.frame_id, repr(p.x), repr(p.y), repr(p.z))

    def on_clock(self, msg: Any) -> None:
        """Follow the run's ticks."""
        self.tick_ns = from_time(msg.clock, self.epoch_ns)

    def on_real(self, msg: Any) -> None:
        if self.signature(msg) in self.ours or msg.pose.covariance[0] < 0.0:   # rogue, or a no-sample marker
            return
        self.template = msg
