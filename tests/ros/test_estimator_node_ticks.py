"""The estimator node shell sorts queued sensor messages by tick. When the rest of the graph moved
on before the estimator finished tick k (a rogue Δv that won the allocator's pairing, a lockstep
timeout), the sensors' messages of tick k+1 can be queued while it processes tick k. Seen in a
loaded run: a real range sample of tick 21 was rejected as "time tag in the future" at tick 20,
and tick 21 had none. Those messages now wait for their tick; one stamped beyond the next tick
(a rogue 'future' sample) is still judged, and rejected, at the tick it arrived in."""
from collections import deque

import numpy as np
import rclpy_messages as build

from starshade_gnc.config import ESTIMATOR_PARAMS, EstimatorConfig
from starshade_gnc.estimator import Estimator
from starshade_gnc.nodes import EstimatorNode
from starshade_msgs_py.params import validate
from starshade_msgs_py.types import NS_PER_S, RangeMeasurement, ShearMeasurement
from starshade_ros import messages as ros

EPOCH = 1_798_761_530_816_082_647
TICK = 20 * NS_PER_S


def _shell() -> EstimatorNode:
    """The shell's tick sorting without a ROS graph: only what `_take_tick` and `_has_sample` read."""
    node = EstimatorNode.__new__(EstimatorNode)
    node.core = Estimator(EstimatorConfig.from_params(validate(ESTIMATOR_PARAMS, {})))
    node.epoch_ns = EPOCH
    node.shear, node.range = deque(), deque()
    return node


def _range(tick_ns: int, offset_ns: int = 0):
    return build.range_msg(RangeMeasurement(tick_ns + offset_ns, 3.5e7, 25.0), tick_ns, EPOCH)


def _shear(tick_ns: int):
    return build.shear_msg(ShearMeasurement(tick_ns, np.array([0.1, -0.2]), np.eye(2) * 1e-4), tick_ns, EPOCH)


def test_a_next_tick_sample_waits_for_its_tick():
    node = _shell()
    node.range.extend([_range(TICK), _range(TICK + NS_PER_S)])
    node.shear.extend([_shear(TICK), build.shear_msg(None, TICK + NS_PER_S, EPOCH)])
    assert [ros.stamp_ns(m, EPOCH) for m in node._take_tick(node.range, TICK)] == [TICK]
    assert [ros.stamp_ns(m, EPOCH) for m in node._take_tick(node.shear, TICK)] == [TICK]
    # the next tick's sample and no-sample marker are still there, and they stand for that tick only
    assert [ros.stamp_ns(m, EPOCH) for m in node.range] == [TICK + NS_PER_S]
    assert len(node.shear) == 1 and ros.is_no_sample(node.shear[0])
    assert not node._has_sample(node.range, TICK) and not node._has_sample(node.shear, TICK)
    assert node._has_sample(node.range, TICK + NS_PER_S) and node._has_sample(node.shear, TICK + NS_PER_S)


def test_a_sample_beyond_the_next_tick_is_judged_at_once():
    node = _shell()
    far = _range(TICK, 10**6 * NS_PER_S)            # inject_fault.py's 'future': 1e6 s ahead
    two_ahead = _range(TICK + 2 * NS_PER_S)
    node.range.extend([_range(TICK), far, two_ahead])
    taken = node._take_tick(node.range, TICK)
    assert len(taken) == 3 and not node.range
    assert node.core.screen(TICK, ros.range_from_msg(far, EPOCH)) == 'time tag in the future'
