"""The declared interfaces of the cores: what each core's `observe`/`step` takes and returns.

A core is any class that satisfies its Protocol here and is built from its node's config object
(`Config.from_params(validated parameters)`); the GNC node shells and the in-process loop pick
the class named by the node's `plugin` parameter (`module:Class`, see `starshade_msgs_py.plugins`),
the way navigation2 selects a controller or planner plugin, without ROS in the core.

Every stepping core returns a named result whose last field is the diagnostics it reports; the
callers use the fields by name, so nothing a core returns is silently dropped. The sensors return
their measurement alone (they report nothing).
"""
from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

from .topics import NODE_ALLOCATOR, NODE_CONTROLLER, NODE_ESTIMATOR
from .types import (
    Attitude,
    BurnReason,
    DeltaVCommand,
    Diagnostic,
    RangeMeasurement,
    RelativeAcceleration,
    RelativeState,
    ShearMeasurement,
    StateEstimate,
    ThrusterCommand,
    Truth,
)


class EstimatorStep(NamedTuple):
    """One estimator step: the estimate at the tick and what the filter reports."""

    estimate: StateEstimate
    diagnostics: list[Diagnostic]


class ControlStep(NamedTuple):
    """One controller step: the Δv command (zero = no burn), why it fires, what it reports."""

    command: DeltaVCommand
    reason: BurnReason
    diagnostics: list[Diagnostic]


class AllocationStep(NamedTuple):
    """One allocator step: the thruster on-times and what the allocator reports."""

    thrusters: ThrusterCommand
    diagnostics: list[Diagnostic]


@runtime_checkable
class ShearSensorCore(Protocol):
    """A shear sensor: the truth of a tick in, a measurement (or None: no sample this tick) out."""

    def observe(self, relative: RelativeState, accel: RelativeAcceleration) -> ShearMeasurement | None:
        """Measure the lateral position of `relative` (tagged with the sensor's own time tag)."""


@runtime_checkable
class RangeSensorCore(Protocol):
    """A range sensor: the truth of a tick in, a measurement (or None) out."""

    def observe(self, relative: RelativeState, accel: RelativeAcceleration) -> RangeMeasurement | None:
        """Measure the telescope–starshade distance of `relative`."""


@runtime_checkable
class AttitudeSensorCore(Protocol):
    """An attitude sensor: the true attitude in, the measured one out."""

    def observe(self, attitude: Attitude) -> Attitude:
        """Measure `attitude`."""


@runtime_checkable
class EstimatorCore(Protocol):
    """A relative-state estimator stepped once per tick (and again for late samples)."""

    def step(self, t_ns: int, shear: ShearMeasurement | None, range_: RangeMeasurement | None,
             burn: DeltaVCommand | None) -> EstimatorStep:
        """The estimate at `t_ns` after the tick's samples and the previous tick's command `burn`."""

    def restore(self, estimate: StateEstimate) -> None:
        """Resume from a published estimate (a restarted node)."""


@runtime_checkable
class ControllerCore(Protocol):
    """A formation controller: the published estimate in, one Δv command out per tick."""

    def step(self, estimate: StateEstimate) -> ControlStep:
        """Decide this tick's command from `estimate`."""


@runtime_checkable
class AllocatorCore(Protocol):
    """A thrust allocator: the Δv command and the measured attitude in, on-times out."""

    def step(self, command: DeltaVCommand, attitude: Attitude) -> AllocationStep:
        """Turn `command` into thruster on-times for the measured `attitude`."""


@runtime_checkable
class EnvironmentCore(Protocol):
    """The truth model: the state of the current tick, then one 1 s step under a command."""

    def truth(self) -> Truth:
        """The truth at the current tick."""

    def step(self, command: ThrusterCommand | None) -> list[Diagnostic]:
        """Execute `command` (None: coast) and advance to the next tick."""


# The nodes whose core is chosen by their `plugin` parameter, with the Protocol it must satisfy.
PLUGGABLE: dict[str, type] = {
    NODE_ESTIMATOR: EstimatorCore,
    NODE_CONTROLLER: ControllerCore,
    NODE_ALLOCATOR: AllocatorCore,
}
