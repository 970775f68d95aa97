"""Alternative cores for the plugin tests: classes that satisfy (or do not) the Protocols of
starshade_msgs_py.interfaces, selected by a node's `plugin` parameter."""
from __future__ import annotations

import numpy as np

from starshade_msgs_py.interfaces import ControlStep
from starshade_msgs_py.types import BurnReason, DeltaVCommand, StateEstimate


class NeverBurn:
    """A controller that never fires: satisfies ControllerCore, so the graph flies it."""

    def __init__(self, config):
        self.config = config
        self.steps = 0

    def step(self, estimate: StateEstimate) -> ControlStep:
        self.steps += 1
        return ControlStep(DeltaVCommand(estimate.stamp_ns, np.zeros(3)), BurnReason.NONE, [])


class RaisesAtStep20(NeverBurn):
    """A controller whose 20th step raises (a core fault the node shell does not catch)."""

    def step(self, estimate: StateEstimate) -> ControlStep:
        if self.steps == 19:
            raise RuntimeError('controller fault at step 20')
        return super().step(estimate)


class NoStep:
    """Not a controller: no `step`."""

    def __init__(self, config):
        self.config = config
