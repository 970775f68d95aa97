"""The starshade's thruster geometry and mass budget, as both the truth model (environment) and the
flight software (allocator) know it. One definition, so that the two agree on every convention.

Layout (docs/design.md, sections 4 and 7; the seeds give no layout): 8 azimuths on the hub rim (radius 5 m),
two thrusters at each azimuth, both canted 45° from the spin axis (body +z), one thrusting toward
+z and one toward −z, mounted `axial_offset_m` above and below the hub plane. The force of every
thruster has an inward radial component, so the pair at one azimuth gives a pure inward radial
force through the spin axis: no torque. Directions are of the force on the spacecraft (the
exhaust leaves the other way), in body frame B.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .params import ParameterError, ParamSpec
from .types import N_THRUSTERS

G0 = 9.80665  # m/s², standard gravity for Isp


@dataclass(frozen=True)
class ThrusterLayout:
    """Thruster positions and unit directions in the body frame, with force and specific impulse."""
    positions: np.ndarray       # (16, 3) m, body frame, from the centre of mass
    directions: np.ndarray      # (16, 3) unit force directions, body frame
    force_n: float              # nominal force of one thruster, N
    isp_s: float                # specific impulse, s

    @property
    def mass_flow_kg_s(self) -> float:
        """Propellant mass flow of one thruster firing at nominal force."""
        return self.force_n / (self.isp_s * G0)


def default_geometry(radius_m: float = 5.0, cant_deg: float = 45.0,
                     axial_offset_m: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Positions and unit force directions of the default 8 × 2 layout; thruster 2j thrusts
    toward +z and 2j+1 toward −z at azimuth j·45°."""
    cant = np.radians(cant_deg)
    positions, directions = [], []
    for j in range(N_THRUSTERS // 2):
        az = 2.0 * np.pi * j / (N_THRUSTERS // 2)
        radial = np.array([np.cos(az), np.sin(az), 0.0])
        for sign in (+1.0, -1.0):
            positions.append(radius_m * radial + np.array([0.0, 0.0, sign * axial_offset_m]))
            directions.append(-np.sin(cant) * radial + np.array([0.0, 0.0, sign * np.cos(cant)]))
    return np.array(positions), np.array(directions)


_POS, _DIR = default_geometry()

THRUSTER_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec('thrusters.positions', [float(x) for x in _POS.ravel()],
              'thruster positions in the body frame, 16 × (x, y, z) flattened (m)', length=3 * N_THRUSTERS,
              minimum=-50.0, maximum=50.0),
    ParamSpec('thrusters.directions', [float(x) for x in _DIR.ravel()],
              'unit force directions in the body frame, 16 × (x, y, z) flattened', length=3 * N_THRUSTERS,
              minimum=-1.0, maximum=1.0),
    ParamSpec('thrusters.force_n', 22.0, 'nominal force of one thruster (N)', minimum=1e-3, maximum=1e4),
    ParamSpec('thrusters.isp_s', 230.0,
              'specific impulse (s); 230 s is typical of flight 22 N bipropellant thrusters', minimum=1.0,
              maximum=1000.0),
    ParamSpec('mass.dry_kg', 1200.0, 'starshade dry mass (kg)', minimum=1.0, maximum=1e5),
    ParamSpec('mass.propellant_kg', 100.0, 'propellant on board as known to the flight software (kg)',
              minimum=0.0, maximum=1e5),
)


def layout_from_params(p: dict[str, Any]) -> ThrusterLayout:
    """The thruster layout from the `thrusters.*` parameters; directions must be unit vectors."""
    positions = np.asarray(p['thrusters.positions'], dtype=float).reshape(N_THRUSTERS, 3)
    directions = np.asarray(p['thrusters.directions'], dtype=float).reshape(N_THRUSTERS, 3)
    norms = np.linalg.norm(directions, axis=1)
    if np.any(np.abs(norms - 1.0) > 1e-6):
        bad = int(np.argmax(np.abs(norms - 1.0)))
        raise ParameterError('thrusters.directions', f'direction of thruster {bad} is not a unit vector')
    return ThrusterLayout(positions, directions, float(p['thrusters.force_n']), float(p['thrusters.isp_s']))


def tilt_basis(directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit axes perpendicular to each direction, (16, 3) each: e1 = normalised d × z_B (or
    d × x_B when d is along z), e2 = d × e1. Angle biases are tilts along e1 and e2."""
    ref = np.where(np.abs(directions[:, 2:3]) > 0.999, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 0.0, 1.0]]))
    e1 = np.cross(directions, ref)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(directions, e1)
    return e1, e2


def tilted_directions(directions: np.ndarray, tilts_rad: np.ndarray) -> np.ndarray:
    """Directions rotated by small tilts (16, 2) rad along (e1, e2) of `tilt_basis` (exact rotation
    by the angle |tilt| about the axis perpendicular to d and the tilt direction)."""
    tilts = np.asarray(tilts_rad, dtype=float).reshape(N_THRUSTERS, 2)
    e1, e2 = tilt_basis(directions)
    towards = tilts[:, :1] * e1 + tilts[:, 1:] * e2
    angle = np.linalg.norm(tilts, axis=1, keepdims=True)
    unit = np.divide(towards, angle, out=np.zeros_like(towards), where=angle > 0)
    tilted: np.ndarray = np.cos(angle) * directions + np.sin(angle) * unit
    return tilted
