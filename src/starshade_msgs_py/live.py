"""Live parameters: a node's parameters changed in flight, without ROS.

A set (from `ros2 param set`, the SetParameters service, or `run_formation.py --set-at`) is
checked the way start-up checks it — each value against its `ParamSpec`, then the whole through
the core's config `from_params` (the cross-checks) — and either refused with a reason, changing
nothing, or queued. The queue is applied at the start of the node's next tick (`apply`): the core
gets the new config, and one `parameter set` diagnostic per key reports it (node, key, old → new,
tick), so it lands in the bag. The node shells and the in-process loop share this class, which
is what keeps a DDS run and an in-process run with the same schedule identical.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

from .diagnostics import DiagMessage
from .params import COMMON_PARAMS, ParameterError, ParamSpec
from .stamps import NS_PER_S
from .types import Diagnostic, Level


class LiveParameters:
    """The current parameters of one node and the changes waiting for its next tick.

    Parameters
    ----------
    node : str
        The node's name (the `name` of its `parameter set` diagnostics).
    specs : sequence of ParamSpec
        Everything the node declares (COMMON_PARAMS are added).
    values : mapping
        The validated start-up values.
    make_config : callable, optional
        The core's `Config.from_params`: builds the new config and raises ParameterError when
        the combination is refused. None for a node without a core config.
    """

    def __init__(self, node: str, specs: Sequence[ParamSpec], values: Mapping[str, Any],
                 make_config: Callable[[dict[str, Any]], Any] | None = None):
        self.node = node
        self.specs = {s.name: s for s in (*COMMON_PARAMS, *specs)}
        self.values = dict(values)
        self.make_config = make_config
        self._pending: dict[str, Any] = {}

    def refusal(self, key: str) -> str | None:
        """Why `key` cannot be set in flight, or None if it can."""
        spec = self.specs.get(key)
        if spec is None:
            return f'{self.node}.{key}: unknown parameter'
        if not spec.live:
            return f'{self.node}.{key}: read-only: fixed for the whole run (not a live parameter)'
        return None

    def propose(self, updates: Mapping[str, Any]) -> str | None:
        """Check `updates` (key → value) together; queue them for the next tick.

        Returns
        -------
        str or None
            The reason for refusing (then nothing is queued), or None when accepted.
        """
        checked: dict[str, Any] = {}
        for key, value in updates.items():
            reason = self.refusal(key)
            if reason is not None:
                return reason
            try:
                checked[key] = self.specs[key].check(value)
            except ParameterError as e:
                return f'{self.node}.{e.key}: {e.problem}'
        if self.make_config is not None:
            try:
                self.make_config({**self.values, **self._pending, **checked})
            except ParameterError as e:
                return f'{self.node}.{e.key}: {e.problem}'
        self._pending.update(checked)
        return None

    def current(self, key: str) -> Any:
        """The value `key` will have from the next tick on (queued or in force)."""
        return self._pending.get(key, self.values[key])

    def apply(self, stamp_ns: int) -> tuple[Any, list[Diagnostic]]:
        """Put the queued changes in force at the tick stamped `stamp_ns`.

        Returns
        -------
        config : Any
            The core's new config, or None when nothing changed (or the node has no config).
        diagnostics : list of Diagnostic
            One `parameter set` status per changed key.
        """
        if not self._pending:
            return None, []
        tick = stamp_ns // NS_PER_S
        diags = [Diagnostic(stamp_ns, Level.OK, self.node, DiagMessage.PARAMETER_SET,
                            {'key': key, 'old': repr(self.values[key]), 'new': repr(value), 'tick': str(tick)})
                 for key, value in self._pending.items()]
        self.values.update(self._pending)
        self._pending.clear()
        config = self.make_config(dict(self.values)) if self.make_config is not None else None
        return config, diags
