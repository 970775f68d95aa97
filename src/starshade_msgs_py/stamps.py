"""Time in the vocabulary: integer nanoseconds everywhere, float seconds only inside the cores.

The one home of the conversions between a `builtin_interfaces/Time`-shaped value (any object with
`sec` and `nanosec`, whether an rclpy message or one deserialised by rosbags), integer
nanoseconds and float seconds, and between the two time bases:

- **sim time**: integer ns since the scenario epoch (0 = the epoch). The cores, the dataclasses of
  `types`, the analysis and every tool's output work in it.
- **ROS time**: integer ns since 1970-01-01T00:00:00 UTC, what `/clock`, every header stamp and
  a bag's log times carry, so that ROS tools show the scenario's date. ROS time = `epoch_ns` +
  sim time, `epoch_ns` being the ROS time of the scenario epoch (`epoch.tdb_jd_to_utc`; the
  `epoch_ros_ns` parameter of every node, the `EPOCH_KEY` custom data of a bag). The message
  builders and decoders are the only place that adds or removes it.
"""
from __future__ import annotations

from typing import Protocol

NS_PER_S = 1_000_000_000
# The custom_data key of a bag's metadata.yaml that holds its `epoch_ns` (decimal); a bag without
# it has stamps in sim time (epoch 0).
EPOCH_KEY = 'starshade.epoch_ros_ns'


class TimeLike(Protocol):
    """Anything shaped like `builtin_interfaces/Time`."""

    sec: int
    nanosec: int


class HeaderLike(Protocol):
    """Anything shaped like `std_msgs/Header` (only the stamp is read)."""

    stamp: TimeLike


def s_to_ns(t_s: float) -> int:
    """Float seconds to integer nanoseconds, rounded to the nearest nanosecond."""
    return round(t_s * NS_PER_S)


def ns_to_s(t_ns: int) -> float:
    """Integer nanoseconds to float seconds."""
    return t_ns / NS_PER_S


def to_ros_ns(sim_ns: int, epoch_ns: int) -> int:
    """Sim time (ns since the scenario epoch) → ROS time (ns since the UNIX epoch, UTC).

    Parameters
    ----------
    sim_ns : int
        Sim time.
    epoch_ns : int
        ROS time of the scenario epoch (0: stamps are sim time, as in bags from before the
        epoch was recorded).

    Returns
    -------
    int
        `epoch_ns + sim_ns`, exact.
    """
    return int(epoch_ns) + int(sim_ns)


def to_sim_ns(ros_ns: int, epoch_ns: int) -> int:
    """ROS time → sim time: the inverse of `to_ros_ns`, exact."""
    return int(ros_ns) - int(epoch_ns)


def split_ns(t_ns: int) -> tuple[int, int]:
    """Integer nanoseconds as (`sec`, `nanosec`) of a `builtin_interfaces/Time`."""
    sec, nanosec = divmod(int(t_ns), NS_PER_S)
    return sec, nanosec


def time_ns(t: TimeLike) -> int:
    """A `builtin_interfaces/Time`-shaped value in integer nanoseconds (exact)."""
    return int(t.sec) * NS_PER_S + int(t.nanosec)


def header_ns(header: HeaderLike) -> int:
    """The stamp of a `std_msgs/Header`-shaped value in integer nanoseconds (exact)."""
    return time_ns(header.stamp)


class TickSequence:
    """The environment's ticks in sim time (convert a /clock with `to_sim_ns` first): whole
    seconds, each one second after the last. A /clock that is
    not the next tick (a foreign clock on the domain, a replay) is not sim time of this run.
    `after_ns` ≥ 0: a restarted node's last known tick (any later whole second may come first)."""

    def __init__(self, after_ns: int = -1):
        self.last_ns: int | None = None
        self._after_ns = after_ns

    def problem(self, t_ns: int) -> str | None:
        """Why `t_ns` is not the next tick (None: it is, and it becomes the last one)."""
        if t_ns % NS_PER_S:
            return 'not a whole second'
        if self.last_ns is None:
            if t_ns <= self._after_ns:
                return 'not after the restored tick'
        elif t_ns != self.last_ns + NS_PER_S:
            return 'not the next tick'
        self.last_ns = t_ns
        return None
