"""The diagnostic vocabulary: the message of every `/diagnostics` status that a consumer acts on.

Producers write these, consumers (the run summary, the recorder, the bag analysis, the
environment's start-up handshake) match them; nobody matches a bare string.
"""
from __future__ import annotations

from enum import StrEnum


class DiagMessage(StrEnum):
    """Messages of the statuses with a meaning beyond their text."""

    READY = 'ready'                     # a node's start-up handshake
    BURN = 'burn'                       # the controller decided a burn (values: reason, Δv, ...)
    BURN_EXECUTED = 'burn executed'     # the environment finished executing a burn
    ALLOCATION = 'allocation'           # the allocator turned a Δv into on-times
    RUN_COMPLETE = 'run complete'       # the environment ran its last tick
    REJECTED = 'rejected'               # prefix: an input refused (`rejected <topic>: <reason>`)


def rejection(topic: str, reason: str) -> str:
    """The message of a status that reports a refused input."""
    return f'{DiagMessage.REJECTED} {topic}: {reason}'


def is_rejection(message: str) -> bool:
    """Whether a status message reports a refused input."""
    return message.startswith(f'{DiagMessage.REJECTED} ')
