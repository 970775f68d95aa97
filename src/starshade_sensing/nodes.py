"""Sensor node shells: each takes the truth of a tick, calls its core, and publishes exactly one
message per tick (a "no sample" marker when the core has no new sample), so the estimator can
wait for one message per sensor per tick. Fault injection (`fault.drop_fraction`) withholds
messages to exercise the estimator's input timeout."""
from __future__ import annotations

from collections import deque

from starshade_msgs_py import cdr
from starshade_msgs_py.params import component_rng
from starshade_msgs_py.shell import NODE_SHELL_PARAMS
from starshade_msgs_py.topics import NODE_ATTITUDE, NODE_RANGE, NODE_SHEAR
from starshade_ros import messages as ros
from starshade_ros.node import GraphNode, run_node

from .attitude import AttitudeSensor
from .config import ATTITUDE_PARAMS, RANGE_PARAMS, SHEAR_PARAMS, AttitudeSensorConfig, RangeConfig, ShearConfig
from .range import RangeSensor
from .shear import ShearSensor


class _TruthPairNode(GraphNode):
    """Pairs /truth/relative and /truth/relative_accel of the same tick, then `measure()`."""
    topic = ''

    def __init__(self, name, specs, make_config):
        super().__init__(name, specs, make_config)
        self.pub(self.topic)
        self._relative: deque = deque()
        self._accel: deque = deque()
        self.sub('/truth/relative', lambda m: self._push(self._relative, m))
        self.sub('/truth/relative_accel', lambda m: self._push(self._accel, m))
        self._faults = component_rng(self.params['seed'], f'{name}/{self.params["fault.seed_stream"]}')

    def _push(self, queue: deque, msg) -> None:
        self.mark_started()
        queue.append(msg)
        while self._relative and self._accel:
            relative = ros.relative_from_msg(self._relative.popleft(), self.epoch_ns)
            accel = ros.accel_from_msg(self._accel.popleft(), self.epoch_ns)
            self.publish_diagnostics(self.apply_live(relative.stamp_ns), relative.stamp_ns)
            msg_out = self.measure(relative, accel)
            self.tick_handled(relative.stamp_ns)
            if self._faults.random() >= self.params['fault.drop_fraction']:
                self.pub(self.topic).publish(msg_out)

    def measure(self, relative, accel):
        raise NotImplementedError


class ShearSensorNode(_TruthPairNode):
    """The shear sensor node shell: truth in, /sensors/shear out."""
    topic = '/sensors/shear'

    def __init__(self):
        super().__init__(NODE_SHEAR, (*SHEAR_PARAMS, *NODE_SHELL_PARAMS[NODE_SHEAR]), ShearConfig.from_params)
        self.core = ShearSensor(ShearConfig.from_params(self.params), component_rng(self.params['seed'], NODE_SHEAR))

    def measure(self, relative, accel):
        """The sensor message of this tick (CDR) from the paired truth."""
        return cdr.shear_cdr(self.core.observe(relative, accel), relative.stamp_ns, self.epoch_ns)


class RangeSensorNode(_TruthPairNode):
    """The range sensor node shell: truth in, /sensors/range out."""
    topic = '/sensors/range'

    def __init__(self):
        super().__init__(NODE_RANGE, (*RANGE_PARAMS, *NODE_SHELL_PARAMS[NODE_RANGE]), RangeConfig.from_params)
        self.core = RangeSensor(RangeConfig.from_params(self.params), component_rng(self.params['seed'], NODE_RANGE))

    def measure(self, relative, accel):
        """The sensor message of this tick (CDR) from the paired truth."""
        return cdr.range_cdr(self.core.observe(relative, accel), relative.stamp_ns, self.epoch_ns)


class AttitudeSensorNode(GraphNode):
    """The attitude sensor node shell: /truth/attitude in, /sensors/attitude out."""
    def __init__(self):
        super().__init__(NODE_ATTITUDE, (*ATTITUDE_PARAMS, *NODE_SHELL_PARAMS[NODE_ATTITUDE]),
                         AttitudeSensorConfig.from_params)
        self.core = AttitudeSensor(AttitudeSensorConfig.from_params(self.params),
                                   component_rng(self.params['seed'], NODE_ATTITUDE))
        self.pub('/sensors/attitude')
        self.sub('/truth/attitude', self._on_attitude)

    def _on_attitude(self, msg) -> None:
        self.mark_started()
        attitude = ros.attitude_from_msg(msg, self.epoch_ns)
        self.publish_diagnostics(self.apply_live(attitude.stamp_ns), attitude.stamp_ns)
        measured = self.core.observe(attitude)
        self.tick_handled(measured.stamp_ns)
        self.pub('/sensors/attitude').publish(cdr.attitude_cdr(measured, self.epoch_ns))


def shear_main(args=None) -> int:
    """Entry point of the shear sensor node (console script starshade-shear-sensor-node)."""
    return run_node(ShearSensorNode, args)


def range_main(args=None) -> int:
    """Entry point of the range sensor node (console script starshade-range-sensor-node)."""
    return run_node(RangeSensorNode, args)


def attitude_main(args=None) -> int:
    """Entry point of the attitude sensor node (console script starshade-attitude-sensor-node)."""
    return run_node(AttitudeSensorNode, args)
