"""The node shells' one module for messages: the vocabulary's decoders (message → dataclass,
`starshade_msgs_py.decode`, shared with the bag tools) and `to_time`.

The nodes publish the contract's messages as CDR bytes written by `starshade_msgs_py.cdr` (the
bytes rclpy would serialise from the equivalent message objects, tests/ros/test_cdr.py), which
saves building a message object per publication. Every conversion is exact for the fields it
carries (float64 stays float64, times are integer ns), so a core fed through messages sees the
same numbers as a core fed directly — except where a standard message cannot carry something,
which `published_estimate` makes explicit. Messages carry ROS time = epoch + sim time
(`stamps.to_ros_ns`; the epoch is the node's `epoch_ros_ns` parameter), so /clock and every header
show the scenario's UTC date.
"""
from __future__ import annotations

from builtin_interfaces.msg import Time

from starshade_msgs_py.decode import (
    accel_from_msg,
    attitude_from_msg,
    delta_v_from_msg,
    diagnostics_from_msg,
    estimate_from_msgs,
    from_time,
    is_no_sample,
    measurement_frame_ok,
    published_estimate,
    range_from_msg,
    relative_from_msg,
    shear_from_msg,
    stamp_ns,
    telescope_from_msg,
    thruster_from_msg,
)
from starshade_msgs_py.stamps import split_ns, to_ros_ns

__all__ = [
    'accel_from_msg', 'attitude_from_msg', 'delta_v_from_msg', 'diagnostics_from_msg', 'estimate_from_msgs',
    'from_time', 'is_no_sample', 'measurement_frame_ok', 'published_estimate', 'range_from_msg',
    'relative_from_msg', 'shear_from_msg', 'stamp_ns', 'telescope_from_msg', 'thruster_from_msg', 'to_time',
]


def to_time(t_ns: int, epoch_ns: int) -> Time:
    """Sim time in integer ns → `builtin_interfaces/Time` in ROS time (exact)."""
    sec, nsec = split_ns(to_ros_ns(t_ns, epoch_ns))
    return Time(sec=sec, nanosec=nsec)
