"""What every node shell shares: parameter declaration from `ParamSpec`s, reliable QoS, the
start-up "ready" handshake, diagnostics publishing (events, logged through the node's ROS logger
to /rosout as well, and a 1 Hz heartbeat), wall-clock timers, the check that every input comes
from the publisher the graph assigns to its topic, and a `main` that turns parameter errors into
exit code 2 and SIGINT/SIGTERM into a clean shutdown."""
from __future__ import annotations

import array
import importlib
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from starshade_msgs_py import cdr
from starshade_msgs_py.diagnostics import DiagMessage, NodeHealth, is_rejection, rejection
from starshade_msgs_py.live import LiveParameters
from starshade_msgs_py.params import COMMON_PARAMS, ParameterError, ParamSpec, validate
from starshade_msgs_py.publishers import FOREIGN_PUBLISHER, CheckedInput, ForeignReports, PublisherCheck
from starshade_msgs_py.stamps import ns_to_s
from starshade_msgs_py.topics import NODE_FAULT_INJECTOR, QOS_DEPTH, SUBSCRIBERS, TOPIC_BY_NAME, publishers_of
from starshade_msgs_py.types import Diagnostic, Level
from starshade_ros.senders import GID_SIZE, SenderSubscription

RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
READY_REPORT_PERIOD_S = 0.5
HEARTBEAT_PERIOD_S = 1.0     # diagnostic_updater's default rate
# Event statuses that are routine bookkeeping: logged at DEBUG, not INFO.
_ROUTINE = (DiagMessage.READY, DiagMessage.ALLOCATION, DiagMessage.STATE)
# A foreign publisher's rejections are reported at once the first time, then summed and reported
# at most once per period (a flood cannot flood /diagnostics); each report carries its `count`.
FOREIGN_REPORT_PERIOD_S = 1.0
# How often held messages (see CheckedInput) are looked at again (wall clock, s).
HOLD_PERIOD_S = 0.01


def message_class(type_name: str) -> Any:
    """'geometry_msgs/msg/Vector3Stamped' -> the rclpy message class."""
    pkg, _, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


def _descriptor(spec: ParamSpec) -> ParameterDescriptor:
    # Read-only unless live: `ros2 param set` is then refused by rclpy itself, with its reason.
    d = ParameterDescriptor(description=spec.description, read_only=not spec.live)
    if spec.minimum is not None and spec.maximum is not None and spec.kind in ('int', 'float'):
        if spec.kind == 'int':
            d.integer_range = [IntegerRange(from_value=int(spec.minimum), to_value=int(spec.maximum), step=0)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(spec.minimum),
                                                         to_value=float(spec.maximum), step=0.0)]
    return d


class GraphNode(Node):
    """Base of every node of the graph. Subclasses pass their parameter specs, create their
    publishers/subscriptions with `pub()`/`sub()`, and call `publish_diagnostics()`.

    Inputs open only once every output is matched (`links_matched`): a node then cannot publish
    before the recorder and its consumers hear it — at start-up, and just as much when the
    orchestrator restarts it mid-run. The environment and the recorder, which start the chain,
    set `defer_inputs = False`."""
    defer_inputs = True
    core: Any = None        # the node's core; a live parameter set replaces its `config`

    def __init__(self, name: str, specs: Sequence[ParamSpec], make_config: Callable[[dict[str, Any]], Any] | None = None,
                 context: Any = None):
        # `context`: rclpy's default context unless given (a test's private one)
        super().__init__(name, automatically_declare_parameters_from_overrides=False, context=context)
        self.params = self._declare(specs)
        # ROS time of sim time 0: what every message builder and decoder of this node adds or
        # removes (starshade_msgs_py.stamps); node logic itself runs on sim time.
        self.epoch_ns: int = self.params['epoch_ros_ns']
        # Live parameters (see starshade_msgs_py.live): checked on set, put in force by
        # `apply_live` at the node's next tick; `make_config` is its core's Config.from_params.
        self.live = LiveParameters(name, specs, self.params, make_config)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._topic_publishers: dict[str, Any] = {}
        self._deferred_inputs: list[tuple[str, Callable[[Any], None], bool]] = []
        self._inputs: list[CheckedInput] = []
        self._sender_subscriptions: list[SenderSubscription] = []
        self._foreign = ForeignReports(FOREIGN_REPORT_PERIOD_S)
        self._hold_timer: Any = None
        self._started = False
        self._last_ready_report = -READY_REPORT_PERIOD_S
        self.diagnostics_pub = self.pub('/diagnostics')
        self.health = NodeHealth(name)
        # One steady clock per node: rclpy's EventsExecutor warns (and slows) past 8 timers on one
        # clock, which the nodes of a composed run would otherwise share.
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        # Wall clock, not sim time: a monitor must hear a node whether or not sim time advances.
        self._heartbeat_timer = self.wall_timer(HEARTBEAT_PERIOD_S, self.publish_heartbeat)
        self._ready_timer = self.wall_timer(self.params.get('ready_period_s', 0.2), self._report_ready)

    # --------------------------------------------------------------------- parameters
    def _declare(self, specs: Sequence[ParamSpec]) -> dict[str, Any]:
        names = {s.name for s in specs} | {s.name for s in COMMON_PARAMS}
        unknown = sorted(set(self._parameter_overrides) - names)
        if unknown:
            raise ParameterError(f'{self.get_name()}.{unknown[0]}', 'unknown parameter')
        values = {}
        for spec in specs:
            default = list(spec.default) if isinstance(spec.default, (list, tuple)) else spec.default
            values[spec.name] = self.declare_parameter(spec.name, default, _descriptor(spec)).value
        values['seed'] = self.declare_parameter('seed', 0, ParameterDescriptor(
            description='run seed', read_only=True)).value
        values['epoch_ros_ns'] = self.declare_parameter('epoch_ros_ns', 0, ParameterDescriptor(
            description='ROS time (ns since 1970-01-01 UTC) of sim time 0, the scenario epoch', read_only=True)).value
        values['use_sim_time'] = self.get_parameter('use_sim_time').value
        return validate(specs, values, where=self.get_name())

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        if any(p.name == 'use_sim_time' for p in parameters):
            return SetParametersResult(successful=False,
                                       reason='use_sim_time: read-only: this graph always runs on /clock')
        updates = {p.name: list(p.value) if isinstance(p.value, array.array) else p.value for p in parameters}
        reason = self.live.propose(updates)
        if reason is not None:
            self.get_logger().warning(f'parameter set refused: {reason}')  # type: ignore[no-untyped-call]
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def apply_live(self, stamp_ns: int) -> list[Diagnostic]:
        """Put accepted parameter sets in force at the tick stamped `stamp_ns` (the core gets its
        new config); returns their `parameter set` diagnostics, to publish with the tick's."""
        config, diags = self.live.apply(stamp_ns)
        if diags:
            self.params.update(self.live.values)
            if config is not None:
                self.core.config = config
        return diags

    def wall_timer(self, period_s: float, callback: Callable[[], None]) -> Any:
        """A timer on the node's steady (wall) clock, which runs whether or not sim time advances."""
        return self.create_timer(period_s, callback, clock=self._steady)

    # --------------------------------------------------------------------- topics
    def pub(self, topic: str) -> Any:
        """The publisher of `topic` (created on first use with the contract type and reliable QoS)."""
        if topic not in self._topic_publishers:
            self._topic_publishers[topic] = self.create_publisher(message_class(TOPIC_BY_NAME[topic].type), topic,
                                                            RELIABLE)
        return self._topic_publishers[topic]

    def sub(self, topic: str, callback: Callable[[Any], None], raw: bool = False, defer: bool = True) -> None:
        """Subscribe, once the outputs are matched if this node defers its inputs. `defer=False`
        for an input that cannot by itself make the node publish (it breaks wait cycles)."""
        if self.defer_inputs and defer:
            self._deferred_inputs.append((topic, callback, raw))
        else:
            self._subscribe(topic, callback, raw)

    def _subscribe(self, topic: str, callback: Callable[[Any], None], raw: bool) -> None:
        subscription, checked = checked_subscription(self, topic, callback, self._on_foreign, self._on_held, raw=raw,
                                                     accept_fault_injector=self.params.get('accept_fault_injector',
                                                                                           False))
        self._inputs.append(checked)
        self._sender_subscriptions.append(subscription)

    @property
    def input_subscriptions(self) -> list[SenderSubscription]:
        """The subscriptions of the node's inputs opened so far."""
        return list(self._sender_subscriptions)

    def _on_foreign(self, topic: str, gid: bytes, name: str) -> None:
        report = self._foreign.rejected(topic, gid, name, wall_time())
        if report is not None:
            self.publish_diagnostics([self._foreign_diagnostic(*report)], self.health.t_ns)

    def _foreign_diagnostic(self, topic: str, gid: bytes, name: str, count: int) -> Diagnostic:
        return Diagnostic(self.health.t_ns, Level.WARN, self.get_name(), rejection(topic, FOREIGN_PUBLISHER),
                          {'reason': FOREIGN_PUBLISHER, 'topic': topic, 'publisher': name, 'gid': gid.hex(),
                           'count': str(count)})

    def _on_held(self) -> None:
        if self._hold_timer is None:
            self._hold_timer = self.wall_timer(HOLD_PERIOD_S, self._release_held)
        elif self._hold_timer.is_canceled():
            self._hold_timer.reset()

    def _release_held(self) -> None:
        now = wall_time()
        if not any([i.release(now) for i in self._inputs]):
            self._hold_timer.cancel()

    def destroy_node(self) -> None:
        """Destroy the node and its inputs (which rclpy's `destroy_node` does not know of)."""
        while self._sender_subscriptions:
            self._sender_subscriptions.pop().destroy()
        super().destroy_node()  # type: ignore[no-untyped-call]  # rclpy's Node has no annotations

    def publish_diagnostics(self, diags: list[Diagnostic], stamp_ns: int) -> None:
        """Publish the event diagnostics `diags` on /diagnostics (nothing when empty), log each
        through the node's logger, and publish a heartbeat at once if the node's level changed."""
        if not diags:
            return
        self.diagnostics_pub.publish(cdr.diagnostics_cdr(diags, stamp_ns, self.epoch_ns))
        for d in diags:
            self._log_event(d)
        if self.health.events(diags):
            self.publish_heartbeat()

    def _log_event(self, d: Diagnostic) -> None:
        values = ', '.join(f'{k}={v}' for k, v in d.values.items())
        text = f'{d.message} at {ns_to_s(d.stamp_ns):.0f} s' + (f' ({values})' if values else '')
        logger = self.get_logger()  # type: ignore[no-untyped-call]  # rclpy's Node.get_logger has no annotations
        if d.level >= Level.ERROR:
            logger.error(text)
        elif d.level == Level.WARN or is_rejection(d.message):
            logger.warning(text)
        elif d.message in _ROUTINE:
            logger.debug(text)
        else:
            logger.info(text)

    def tick_handled(self, stamp_ns: int) -> None:
        """Account one tick this node handled (for its heartbeat only)."""
        self.health.tick(stamp_ns)

    def publish_heartbeat(self) -> None:
        """Publish the node's status summary on /diagnostics (see `NodeHealth`), after the foreign
        publishers' rejections summed since their last report."""
        due = self._foreign.due(wall_time())
        if due:
            self.publish_diagnostics([self._foreign_diagnostic(*r) for r in due], self.health.t_ns)
        status = self.health.heartbeat()
        self.diagnostics_pub.publish(cdr.diagnostics_cdr([status], status.stamp_ns, self.epoch_ns))

    # --------------------------------------------------------------------- start-up handshake
    def links_matched(self) -> bool:
        """Every publisher of ours sees at least as many matched subscriptions as the graph has
        subscribers of that topic (SUBSCRIBERS), so no tick-0 message can be lost."""
        for topic, publisher in self._topic_publishers.items():
            expected = SUBSCRIBERS.get(topic, ())
            if publisher.get_subscription_count() < len(expected):
                return False
            # A count alone is fooled by an extra subscriber (the orchestrator's monitor, a tool)
            # matched before one of the graph's own: each of those must be there by name too.
            if expected and not set(expected) <= {e.node_name for e in self.get_subscriptions_info_by_topic(topic)}:
                return False
        return True

    def extra_ready_condition(self) -> bool:
        """A node-specific condition for reporting ready (True by default)."""
        return True

    def mark_started(self) -> None:
        """Called when the first tick arrives: stop the ready reports."""
        if not self._started:
            self._started = True
            self._ready_timer.cancel()

    def _report_ready(self) -> None:
        if self._started or not (self.links_matched() and self.extra_ready_condition()):
            return
        while self._deferred_inputs:
            self._subscribe(*self._deferred_inputs.pop(0))
        now = wall_time()
        if now - self._last_ready_report >= READY_REPORT_PERIOD_S:   # the check runs more often
            self._last_ready_report = now
            self.publish_diagnostics([Diagnostic(0, Level.OK, self.get_name(), DiagMessage.READY)], 0)


def checked_subscription(node: Node, topic: str, callback: Callable[[Any], None],
                         on_foreign: Callable[[str, bytes, str], None], on_held: Callable[[], None],
                         raw: bool = False, accept_fault_injector: bool = False) -> tuple[SenderSubscription, CheckedInput]:
    """Subscribe `node` to the contract topic `topic` behind a publisher check: `callback` gets
    only the messages of the node(s) the graph assigns to the topic (and of the fault injector if
    `accept_fault_injector`); see `starshade_msgs_py.publishers.CheckedInput` for `on_foreign`
    and `on_held` (a caller that never calls `release` still gets a held publisher's messages
    with its next one).

    Returns
    -------
    (SenderSubscription, CheckedInput)
        The subscription and the check in front of `callback`.
    """
    accepted = publishers_of(topic) + ((NODE_FAULT_INJECTOR,) if accept_fault_injector else ())

    def publisher_gids() -> list[tuple[bytes, str]]:
        return [(bytes(e.endpoint_gid[:GID_SIZE]), e.node_name) for e in node.get_publishers_info_by_topic(topic)]
    checked = CheckedInput(PublisherCheck(topic, accepted, publisher_gids), callback, on_foreign, on_held, wall_time)
    return SenderSubscription(node, message_class(TOPIC_BY_NAME[topic].type), topic, RELIABLE, checked.receive,
                              raw=raw), checked


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Entry point body of every node: init, build, spin (EventsExecutor, the fastest rclpy
    executor here), shut down cleanly on SIGINT/SIGTERM. A bad parameter exits 2 with one line."""
    rclpy.init(args=args if args is not None else sys.argv)
    node = None
    code = 0
    try:
        node = factory()
        executor = EventsExecutor()
        executor.add_node(node)
        while rclpy.ok() and not getattr(node, 'finished', False):
            executor.spin_once(timeout_sec=0.1)
        code = getattr(node, 'exit_code', 0)
    except ParameterError as e:
        print(f'error: {e}', file=sys.stderr)
        code = 2
    except rclpy.exceptions.InvalidParameterTypeException as e:
        print(f'error: {e}', file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
    except Exception:
        if rclpy.ok():
            raise
        code = 0        # stopped (SIGINT/SIGTERM) while rclpy was still setting the node up
    finally:
        if node is not None:
            closer = getattr(node, 'close', None)
            if closer is not None:
                closer()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def wall_time() -> float:
    """Monotonic wall-clock time in seconds (the steady clock of the timers)."""
    return time.monotonic()
