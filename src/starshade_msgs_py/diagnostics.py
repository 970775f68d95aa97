"""The diagnostic vocabulary: the message of every `/diagnostics` status that a consumer acts on.

Producers write these, consumers (the run summary, the recorder, the bag analysis, the
environment's start-up handshake) match them; nobody matches a bare string.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from enum import StrEnum

from .stamps import ns_to_s
from .types import Diagnostic, Level


class DiagMessage(StrEnum):
    """Messages of the statuses with a meaning beyond their text."""

    READY = 'ready'                     # a node's start-up handshake
    BURN = 'burn'                       # the controller decided a burn (values: reason, Δv, ...)
    BURN_EXECUTED = 'burn executed'     # the environment finished executing a burn
    ALLOCATION = 'allocation'           # the allocator turned a Δv into on-times
    RUN_COMPLETE = 'run complete'       # the environment ran its last tick
    REJECTED = 'rejected'               # prefix: an input refused (`rejected <topic>: <reason>`)
    PARAMETER_SET = 'parameter set'     # a live parameter changed in flight (values: key, old, new, tick)
    STATE = 'state'                     # a core's state beyond what it publishes, for a restart (values: see its core)
    LOCKSTEP_HELD = 'lockstep held'     # the environment waited for a restarted node (values: node, held_s, tick)


def rejection(topic: str, reason: str) -> str:
    """The message of a status that reports a refused input."""
    return f'{DiagMessage.REJECTED} {topic}: {reason}'


def is_rejection(message: str) -> bool:
    """Whether a status message reports a refused input."""
    return message.startswith(f'{DiagMessage.REJECTED} ')


# Every heartbeat status carries this key (its sequence number), and no event status does: the
# consumers that count events (run statistics, bag analysis) skip the statuses that have it.
HEARTBEAT_KEY = 'heartbeat'


def is_heartbeat(values: Mapping[str, str]) -> bool:
    """Whether a status (given by its key/values) is a node's periodic heartbeat, not an event."""
    return HEARTBEAT_KEY in values


class NodeHealth:
    """A node's status the way `diagnostic_updater` reports it: a periodic summary (level, message,
    key values) that monitors read instead of the events. Fed the node's handled ticks and its event
    diagnostics; it never feeds anything back, so it cannot change what the node computes.

    The heartbeat's level is the worst level of the events since the previous heartbeat (OK when
    there were none), its message the latest of those worst events.

    Parameters
    ----------
    name : str
        The node's name (the `name` of its statuses).
    """

    def __init__(self, name: str):
        self.name = name
        self.ticks = 0
        self.t_ns = 0
        self.rejections = 0
        self.errors = 0
        self.last_burn_s: float | None = None
        self.published_level = Level.OK
        self.sequence = 0
        self._worst = Level.OK
        self._worst_message = ''

    def tick(self, stamp_ns: int) -> None:
        """Account one handled tick (the sim time of its stamp, ns)."""
        self.ticks += 1
        self.t_ns = stamp_ns

    def events(self, diags: Sequence[Diagnostic]) -> bool:
        """Account event diagnostics; True when the level now differs from the last heartbeat's
        (the node should publish a heartbeat at once)."""
        for d in diags:
            if is_rejection(d.message):
                self.rejections += 1
            if d.level >= Level.ERROR:
                self.errors += 1
            if d.message in (DiagMessage.BURN, DiagMessage.BURN_EXECUTED):
                self.last_burn_s = ns_to_s(d.stamp_ns)
            if d.level >= self._worst and d.level > Level.OK:
                self._worst, self._worst_message = d.level, d.message
        return self._worst != self.published_level

    def heartbeat(self) -> Diagnostic:
        """The status to publish now; starts the next accounting period."""
        level, message = self._worst, self._worst_message
        self.sequence += 1
        self.published_level = level
        self._worst, self._worst_message = Level.OK, ''
        text = 'running' if level == Level.OK else f'{level.name.lower()} since last report: {message}'
        values = {HEARTBEAT_KEY: str(self.sequence), 'ticks_handled': str(self.ticks),
                  'sim_time_s': f'{ns_to_s(self.t_ns):.3f}', 'rejections_total': str(self.rejections),
                  'errors_total': str(self.errors),
                  'last_burn_s': 'none' if self.last_burn_s is None else f'{self.last_burn_s:.3f}'}
        return Diagnostic(self.t_ns, level, self.name, text, values)
