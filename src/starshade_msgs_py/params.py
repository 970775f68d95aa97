"""Parameter specifications shared by the nodes (which declare them as ROS parameters) and the
in-process simulation (which validates the same scenario YAML without ROS).

A component lists its parameters as `ParamSpec`s next to its config dataclass; `validate()` turns a
raw dict (from YAML or from ROS) into a checked dict with every default filled in, or raises
`ParameterError` naming the key.
"""
from __future__ import annotations

import math
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np


class ParameterError(ValueError):
    """A parameter is unknown, of the wrong type or out of range. `key` names it."""

    def __init__(self, key: str, problem: str):
        super().__init__(f'{key}: {problem}')
        self.key = key
        self.problem = problem


@dataclass(frozen=True)
class ParamSpec:
    """One parameter. Its type is the type of `default` (bool, int, float, str, or a list of
    float/int/str). `minimum`/`maximum` bound numbers and every element of number lists;
    `length` fixes a list's length; `choices` restricts strings. `live` parameters may change in
    flight (`ros2 param set`, `run_formation.py --set-at`); every other one is read-only once the
    node runs."""
    name: str
    default: Any
    description: str
    minimum: float | None = None
    maximum: float | None = None
    length: int | None = None
    choices: tuple[str, ...] | None = None
    live: bool = False

    @property
    def kind(self) -> str:
        """The value's kind: 'bool', 'int', 'float', 'str' or 'list'."""
        d = self.default
        if isinstance(d, bool):
            return 'bool'
        if isinstance(d, int):
            return 'int'
        if isinstance(d, float):
            return 'float'
        if isinstance(d, str):
            return 'str'
        if isinstance(d, (list, tuple)):
            if all(isinstance(x, str) for x in d) and d:
                return 'str[]'
            if all(isinstance(x, int) and not isinstance(x, bool) for x in d) and d:
                return 'int[]'
            return 'float[]'
        raise TypeError(f'unsupported default for {self.name}: {d!r}')

    def check(self, value: Any) -> Any:
        """Return `value` coerced to this parameter's type, or raise ParameterError."""
        kind = self.kind
        if kind == 'bool':
            if not isinstance(value, bool):
                raise ParameterError(self.name, f'expected true/false, got {value!r}')
            return value
        if kind == 'str':
            if not isinstance(value, str):
                raise ParameterError(self.name, f'expected a string, got {value!r}')
            if self.choices and value not in self.choices:
                raise ParameterError(self.name, f'{value!r} is not one of {", ".join(self.choices)}')
            return value
        if kind in ('int', 'float'):
            return self._number(value, kind, self.name)
        if not isinstance(value, (list, tuple, np.ndarray)) or isinstance(value, str):
            raise ParameterError(self.name, f'expected a list, got {value!r}')
        values = list(value)
        if self.length is not None and len(values) != self.length:
            raise ParameterError(self.name, f'expected {self.length} values, got {len(values)}')
        if kind == 'str[]':
            if not all(isinstance(v, str) for v in values):
                raise ParameterError(self.name, 'expected a list of strings')
            return values
        elem = 'int' if kind == 'int[]' else 'float'
        return [self._number(v, elem, f'{self.name}[{i}]') for i, v in enumerate(values)]

    def _number(self, value: Any, kind: str, key: str) -> float | int:
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise ParameterError(key, f'expected a number, got {value!r}')
        number: float | int
        if kind == 'int':
            if isinstance(value, (float, np.floating)):
                raise ParameterError(key, f'expected an integer, got {value!r}')
            number = int(value)
        else:
            number = float(value)
            if not math.isfinite(number):
                raise ParameterError(key, f'must be finite, got {number!r}')
        if self.minimum is not None and number < self.minimum:
            raise ParameterError(key, f'{number!r} is below the minimum {self.minimum!r}')
        if self.maximum is not None and number > self.maximum:
            raise ParameterError(key, f'{number!r} is above the maximum {self.maximum!r}')
        return number


# Parameters every node accepts: ROS's own and the run-wide ones the orchestrator sets.
COMMON_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec('use_sim_time', True, 'follow /clock (always true in this graph)'),
    ParamSpec('seed', 0, 'run seed: every per-event random stream is derived from it', minimum=0),
    ParamSpec('epoch_ros_ns', 0, 'ROS time (ns since 1970-01-01 UTC) of sim time 0, the scenario epoch: every stamp '
                                 'published is this plus sim time (set by the orchestrator from epoch_tdb_jd)',
              minimum=0),
)


def mark_live(specs: Sequence[ParamSpec], *names: str) -> tuple[ParamSpec, ...]:
    """`specs` with the parameters `names` marked live (settable in flight).

    Parameters
    ----------
    specs : sequence of ParamSpec
        A component's parameters.
    *names : str
        The ones its core reads afresh at every step, so a new config takes effect at once.

    Returns
    -------
    tuple of ParamSpec
        The same specs, those named with `live=True`; an unknown name raises KeyError.
    """
    unknown = set(names) - {s.name for s in specs}
    if unknown:
        raise KeyError(f'no such parameter: {", ".join(sorted(unknown))}')
    return tuple(replace(s, live=True) if s.name in names else s for s in specs)


def validate(specs: Sequence[ParamSpec], values: dict[str, Any], where: str = '') -> dict[str, Any]:
    """Check `values` against `specs` (plus COMMON_PARAMS); return every parameter with defaults
    filled in. Unknown keys are errors: a typo must not silently fall back to a default."""
    prefix = f'{where}.' if where else ''
    known = {s.name: s for s in (*COMMON_PARAMS, *specs)}
    out = {name: s.default for name, s in known.items()}
    for key, value in values.items():
        if key not in known:
            raise ParameterError(prefix + key, 'unknown parameter')
        try:
            out[key] = known[key].check(value)
        except ParameterError as e:
            raise ParameterError(prefix + e.key, e.problem) from None
    return out


def flatten(nested: dict[str, Any], prefix: str = '') -> dict[str, Any]:
    """{'a': {'b': 1}} -> {'a.b': 1}, the way ROS names nested YAML parameters."""
    out: dict[str, Any] = {}
    for k, v in nested.items():
        key = f'{prefix}{k}'
        if isinstance(v, dict):
            out.update(flatten(v, key + '.'))
        else:
            out[key] = v
    return out


def component_rng(seed: int, stream: str) -> np.random.Generator:
    """The random stream of one component for one run: the same (seed, stream) gives the same
    draws in a DDS node and in the in-process loop, whatever else runs."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(stream.encode())]))
