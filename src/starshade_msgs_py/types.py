"""The vocabulary shared by every core: plain dataclasses, numpy arrays, no ROS.

Conventions (all cores and all topics):
- Times are integer nanoseconds of sim time (`*_ns`), so that a value survives the round trip
  through `builtin_interfaces/Time` exactly; cores convert to float seconds with `ns_to_s`.
  Sim time 0 is the scenario epoch (`epoch_tdb_jd`).
- Vectors are float64 numpy arrays of shape (3,), SI units (REP-103): m, m/s, m/s², rad, rad/s.
- Frame F ("formation"): origin at the telescope, +z along the line of sight to the star,
  x/y lateral, inertially fixed for a run. Frame B ("starshade_body"): +z the spin axis.
- Quaternions are (x, y, z, w) as in geometry_msgs, rotating B vectors into F.
- Covariances are full 3x3 (or 9x9) float64 arrays.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from numpy.typing import ArrayLike

from .stamps import NS_PER_S, ns_to_s, s_to_ns

# The time conversions are re-exported: the cores import them with the dataclasses they stamp.
__all__ = [
    'NS_PER_S', 'N_THRUSTERS', 'Attitude', 'BurnReason', 'DeltaVCommand', 'Diagnostic', 'Level', 'RangeMeasurement',
    'RelativeAcceleration', 'RelativeState', 'ShearMeasurement', 'StateEstimate', 'TelescopeState',
    'ThrusterCommand', 'Truth', 'ns_to_s', 's_to_ns',
]

N_THRUSTERS = 16


def _vec(x: ArrayLike) -> np.ndarray:
    return np.asarray(x, dtype=float).reshape(3)


# ----------------------------------------------------------------------------- truth (environment)

@dataclass
class TelescopeState:
    """Telescope barycentric state, ICRF axes (frame `icrf`)."""
    stamp_ns: int
    position: np.ndarray        # m
    velocity: np.ndarray        # m/s


@dataclass
class RelativeState:
    """Starshade relative to the telescope in frame F (truth or any other relative state)."""
    stamp_ns: int
    position: np.ndarray        # m; z is the telescope-starshade distance along the LOS
    velocity: np.ndarray        # m/s


@dataclass
class RelativeAcceleration:
    """True non-thrust relative acceleration in F (differential gravity + differential SRP)."""
    stamp_ns: int
    acceleration: np.ndarray    # m/s²


@dataclass
class Attitude:
    """Attitude of body B with respect to F and body rates (truth or measurement)."""
    stamp_ns: int
    quaternion: np.ndarray      # (x, y, z, w), rotates B vectors into F
    body_rate: np.ndarray       # rad/s, in B
    quaternion_cov: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))  # rad², small-angle
    rate_cov: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))        # (rad/s)²


@dataclass
class Truth:
    """Everything the environment publishes for one tick."""
    stamp_ns: int
    telescope: TelescopeState
    relative: RelativeState
    relative_accel: RelativeAcceleration
    attitude: Attitude
    mass_kg: float              # true starshade mass (dry + remaining propellant)


# ----------------------------------------------------------------------------- measurements

@dataclass
class ShearMeasurement:
    """Lateral offset (x, y) of the starshade from the LOS in F. stamp = the sensor's time tag."""
    stamp_ns: int
    shear: np.ndarray           # (2,) m
    covariance: np.ndarray      # (2, 2) m²


@dataclass
class RangeMeasurement:
    """Telescope-starshade distance (F z). stamp = the sensor's time tag."""
    stamp_ns: int
    range_m: float
    variance: float             # m²


# ----------------------------------------------------------------------------- GNC

@dataclass
class StateEstimate:
    """9-state estimate in F: position, velocity, acceleration (non-thrust), with covariance."""
    stamp_ns: int
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    covariance: np.ndarray      # (9, 9), order [p, v, a]


class BurnReason(IntEnum):
    """Why the controller fired; reported on /diagnostics (Vector3Stamped has no field for it)."""
    NONE = 0
    INNER = 1       # nominal: inner threshold crossed on the acceleration side
    OUTER = 2       # correction: outer threshold crossed moving outward


@dataclass
class DeltaVCommand:
    """Velocity change to realise, in F, one nominal command-to-thrust delay after `stamp_ns`
    (the tick at which it was commanded). The zero vector means no burn."""
    stamp_ns: int
    delta_v: np.ndarray         # m/s in F

    @property
    def is_burn(self) -> bool:
        """Whether the command fires at all."""
        # count_nonzero (NaN counts) rather than np.any: this runs several times a tick, and the
        # reduction's Python wrapper costs more than the test
        return bool(np.count_nonzero(self.delta_v))


@dataclass
class ThrusterCommand:
    """On-times (s) of the 16 thrusters for a burn starting one nominal delay after `stamp_ns`.
    All zero = no burn."""
    stamp_ns: int
    on_times: np.ndarray        # (16,) s

    @property
    def is_burn(self) -> bool:
        """Whether the command fires at all."""
        return bool(np.count_nonzero(np.asarray(self.on_times) > 0.0))


class Level(IntEnum):
    """diagnostic_msgs/DiagnosticStatus levels."""
    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


@dataclass
class Diagnostic:
    """One diagnostic status: `name` is the reporting component ('estimator', ...), `message` a
    short human sentence, `values` key/value strings for machines (counts, reasons, numbers)."""
    stamp_ns: int
    level: Level
    name: str
    message: str
    values: dict[str, str] = field(default_factory=dict)
