"""Strict JSON for every file the project writes (summaries, reports, campaign and comparison files).

JSON has no NaN or Infinity, and `json.dumps` writes them by default as the non-standard constants
that `JSON.parse` and jq refuse. Every writer goes through `dumps` here: numpy scalars and arrays
become plain numbers and lists, and a float that is not finite becomes `null` (a value that does
not exist: the mean drift of a run without drifts, a ratio to an undefined ideal). `loads` is the
matching strict reader: it refuses the non-standard constants, so a test can prove a file is JSON.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np


def to_plain(obj: Any) -> Any:
    """`obj` with numpy values as Python values and every non-finite float as None.

    Parameters
    ----------
    obj : Any
        Nested dicts, lists and tuples of numbers, strings, booleans, None and numpy values.

    Returns
    -------
    Any
        The same structure made of JSON-representable values only (tuples become lists).
    """
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_plain(obj.tolist())
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def dumps(obj: Any, indent: int | None = None) -> str:
    """Strict JSON text of `obj` (see `to_plain`); raises ValueError if anything non-finite is left."""
    return json.dumps(to_plain(obj), indent=indent, allow_nan=False)


def write_json(path: Path | str, obj: Any, indent: int = 2) -> None:
    """Write `obj` as strict JSON ending in a newline."""
    Path(path).write_text(dumps(obj, indent=indent) + '\n')


def _refuse_constant(name: str) -> Any:
    raise ValueError(f'not JSON: {name}')


def loads(text: str) -> Any:
    """Parse strict JSON: NaN, Infinity and -Infinity are refused with ValueError."""
    return json.loads(text, parse_constant=_refuse_constant)


def as_float(value: float | None) -> float:
    """A number read back from strict JSON, None (a value that does not exist) as NaN."""
    return math.nan if value is None else float(value)
