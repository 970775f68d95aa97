"""Who may publish what: every node of the graph accepts a topic's messages only from the node the
contract assigns to it (`topics.publishers_of`), told by the publisher's GID, which the node
shell maps to a node name with the ROS graph. Plain Python (no rclpy), the shell feeds it.

`PublisherCheck` decides per GID (cached: one dict lookup per message), `CheckedInput` puts it
in front of a node's handler (holding a message whose publisher the graph has not named yet),
`ForeignReports` rate-limits the reports of the rejected ones.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

FOREIGN_PUBLISHER = 'foreign publisher'
# What the graph reports for an endpoint whose participant has not yet announced its nodes.
NODE_NAME_UNKNOWN = '_NODE_NAME_UNKNOWN_'
UNNAMED = 'a participant without a node name'
# Messages of a publisher the graph has not named yet (its participant's node list is still on
# its way) wait for its name, in order, this long at most; then they are a foreign publisher's.
HOLD_LIMIT_S = 10.0
# An undecided publisher is looked up in the graph again at most this often (s).
LOOKUP_PERIOD_S = 0.005


class PublisherCheck:
    """Accepts a topic's messages only from the node(s) the graph assigns to it.

    A GID is looked up once in the graph (`lookup`: the topic's publishers as (gid, node name));
    its verdict is cached, so the per-message cost is one dict lookup. An unknown GID (a
    restarted node has a new one) refreshes the cache. A publisher whose node name the graph does
    not know yet (its participant's node list has not arrived) is undecided: `verdict` returns
    None, and the graph is asked again for it at most every `LOOKUP_PERIOD_S` (a flood from a
    participant that never names itself costs no graph query per message).

    Parameters
    ----------
    topic : str
        The topic.
    accepted : iterable of str
        The node names whose messages are taken.
    lookup : callable
        Returns the topic's publishers now, as (gid bytes, node name) pairs.
    """

    def __init__(self, topic: str, accepted: Iterable[str], lookup: Callable[[], Iterable[tuple[bytes, str]]]):
        self.topic = topic
        self.accepted = frozenset(accepted)
        self._lookup = lookup
        self._verdicts: dict[bytes, bool] = {}
        self._undecided_since: dict[bytes, float] = {}     # GID -> time of its last lookup
        self.names: dict[bytes, str] = {}

    def cached(self, gid: bytes) -> bool | None:
        """The verdict on `gid` if already decided (one dict lookup), else None."""
        return self._verdicts.get(gid)

    def verdict(self, gid: bytes, now: float) -> bool | None:
        """True: accept; False: a foreign publisher; None: not identifiable yet (`now`: the
        time, s, which paces the lookups of an undecided GID)."""
        known = self._verdicts.get(gid)
        if known is not None:
            return known
        last = self._undecided_since.get(gid)
        if last is not None and now - last < LOOKUP_PERIOD_S:
            return None
        for endpoint_gid, node_name in self._lookup():
            if node_name and node_name != NODE_NAME_UNKNOWN and endpoint_gid not in self._verdicts:
                self._verdicts[endpoint_gid] = node_name in self.accepted
                self.names[endpoint_gid] = node_name
                self._undecided_since.pop(endpoint_gid, None)
        verdict = self._verdicts.get(gid)
        if verdict is None:
            self._undecided_since[gid] = now
        return verdict

    def name(self, gid: bytes) -> str:
        """The node name of `gid` if the graph told it."""
        return self.names.get(gid, UNNAMED)


class CheckedInput:
    """One input of a node behind its `PublisherCheck`: a message from an accepted publisher goes
    to the callback, one from a foreign publisher to `on_foreign(topic, gid, name)` (and nowhere
    else), and one from a publisher the graph has not named yet is held until it is named (or
    `HOLD_LIMIT_S` passed: rejected as foreign). Holding is per publisher: its later messages
    queue behind its held ones, so the callback sees each publisher's messages in the order they
    were sent, and the messages of publishers already known are never held up.

    Parameters
    ----------
    check : PublisherCheck
        Who may publish the topic.
    callback : callable
        The node's handler of one message.
    on_foreign : callable
        Called with (topic, gid, node name) for each message rejected.
    on_held : callable
        Called when a message starts waiting (the node then calls `release` periodically).
    clock : callable
        The time now (s; the node's wall clock: how long a message waits).
    """

    def __init__(self, check: PublisherCheck, callback: Callable[[Any], None],
                 on_foreign: Callable[[str, bytes, str], None], on_held: Callable[[], None],
                 clock: Callable[[], float]):
        self.check = check
        self._clock = clock
        self._callback = callback
        self._on_foreign = on_foreign
        self._on_held = on_held
        self._held: dict[bytes, deque[tuple[float, Any]]] = {}

    def receive(self, msg: Any, gid: bytes) -> None:
        """One message and its publisher's GID (the SenderSubscription callback)."""
        queue = self._held.get(gid)
        if queue is not None:
            now = self._clock()
            queue.append((now, msg))
            self._release(gid, now)
            return
        verdict = self.check.cached(gid)
        if verdict is None:
            verdict = self.check.verdict(gid, self._clock())
        if verdict:
            self._callback(msg)
        elif verdict is None:
            self._held[gid] = deque([(self._clock(), msg)])
            self._on_held()
        else:
            self._on_foreign(self.check.topic, gid, self.check.name(gid))

    def release(self, now: float) -> bool:
        """Deliver or reject the held messages that can be decided now; True if any still waits."""
        for gid in list(self._held):
            self._release(gid, now)
        return bool(self._held)

    def _release(self, gid: bytes, now: float) -> None:
        queue = self._held[gid]
        verdict = self.check.verdict(gid, now)
        while queue:
            if verdict is None and now - queue[0][0] < HOLD_LIMIT_S:
                return
            _, msg = queue.popleft()
            if verdict:
                self._callback(msg)
            else:
                self._on_foreign(self.check.topic, gid, self.check.name(gid))
        del self._held[gid]


class ForeignReports:
    """Rate-limits the reports of rejected foreign messages: per (topic, publisher GID) the first
    rejection is reported at once, later ones are summed and become due `period_s` after that
    topic and publisher's previous report.

    Parameters
    ----------
    period_s : float
        The shortest interval between two reports of one topic and publisher (wall clock, s).
    """

    def __init__(self, period_s: float):
        self.period_s = period_s
        self._last: dict[tuple[str, bytes], float] = {}
        self._pending: dict[tuple[str, bytes], tuple[str, int]] = {}

    def rejected(self, topic: str, gid: bytes, name: str, now: float) -> tuple[str, bytes, str, int] | None:
        """Account one rejection; the report (topic, gid, name, count) to publish now, if any."""
        key = (topic, gid)
        _, count = self._pending.pop(key, (name, 0))
        count += 1
        last = self._last.get(key)
        if last is None or now - last >= self.period_s:
            self._last[key] = now
            return topic, gid, name, count
        self._pending[key] = (name, count)
        return None

    def due(self, now: float) -> list[tuple[str, bytes, str, int]]:
        """The summed reports whose period has passed (each then starts a new period)."""
        out = []
        for key, (name, count) in list(self._pending.items()):
            if now - self._last[key] >= self.period_s:
                del self._pending[key]
                self._last[key] = now
                out.append((*key, name, count))
        return out
