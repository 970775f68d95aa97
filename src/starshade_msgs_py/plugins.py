"""Selecting a core by name: the `plugin` parameter (`module:Class`) of a pluggable node.

The class is imported when a node (or the in-process loop, or the scenario validation) asks for
it, and must satisfy the node's Protocol in `starshade_msgs_py.interfaces`; anything else is a
`ParameterError` naming the `plugin` key, so a bad choice fails before the run as any other bad
parameter does.
"""
from __future__ import annotations

import importlib
from typing import Any

from .interfaces import PLUGGABLE
from .params import ParameterError

KEY = 'plugin'


def load_plugin(node: str, path: str) -> Any:
    """The core class named by `path` (`module:Class`) for pluggable `node`.

    Parameters
    ----------
    node : str
        A node of `interfaces.PLUGGABLE`.
    path : str
        `package.module:ClassName`.

    Returns
    -------
    type
        The class, checked against the node's Protocol (it has every method the Protocol names).

    Raises
    ------
    ParameterError
        If the path is malformed, cannot be imported, or names something that is not a class
        satisfying the Protocol.
    """
    protocol = PLUGGABLE[node]
    module, sep, name = path.partition(':')
    if not sep or not module or not name:
        raise ParameterError(KEY, f'{path!r}: expected module:Class')
    try:
        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as e:
        raise ParameterError(KEY, f'{path!r}: cannot be imported ({e})') from None
    if not isinstance(cls, type) or not issubclass(cls, protocol):
        raise ParameterError(KEY, f'{path!r} is not a class satisfying {protocol.__name__} '
                                  f'(starshade_msgs_py.interfaces)')
    return cls
