"""Time in the vocabulary: integer nanoseconds everywhere, float seconds only inside the cores.

The one home of the conversions between a `builtin_interfaces/Time`-shaped value (any object with
`sec` and `nanosec`, whether an rclpy message or one deserialised by rosbags), integer
nanoseconds and float seconds.
"""
from __future__ import annotations

from typing import Protocol

NS_PER_S = 1_000_000_000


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
    """The environment's ticks: whole seconds, each one second after the last. A /clock that is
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
