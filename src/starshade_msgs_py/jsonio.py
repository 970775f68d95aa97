"""JSON output of run records: the one `default` hook for numpy values.

Summaries, campaign records and reports hold numpy scalars and arrays; `json.dumps(...,
default=json_default)` writes them as plain JSON numbers and lists.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np


def json_default(x: Any) -> Any:
    """Numpy scalars and arrays as plain JSON (the `default` hook of `json.dumps`)."""
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(type(x))


def write_json(path: Path, obj: Any, indent: int = 2) -> None:
    """Write `obj` as JSON with numpy values converted, ending in a newline."""
    Path(path).write_text(json.dumps(obj, indent=indent, default=json_default) + '\n')
