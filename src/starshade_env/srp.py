"""Solar radiation pressure: flat plate (starshade) and sun-facing cannonball (telescope).

Flat plate (Montenbruck & Gill, Satellite Orbits, eq. 3.75), with ŝ the unit vector from the
plate to the Sun, n̂ the plate normal turned to the sunlit side, cos θ = n̂·ŝ ≥ 0:

    F = −P·A·cos θ·[(1 − c_s)·ŝ + 2·(c_s·cos θ + c_d/3)·n̂],   P = P_1au·(1 au / r)²

with c_a + c_s + c_d = 1 (absorbed and diffusely reflected light both push along −ŝ). The force
vanishes edge-on (cos θ = 0). The two faces are treated alike; no shadowing at L2.
Telescope: a = −C_r·(A/m)·P·ŝ (documented simple model, docs/design.md section 4).
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from .ephemeris import AU_M


def flat_plate_force(sun_vector_m: ArrayLike, normal: ArrayLike, area_m2: float, specular: float, diffuse: float,
                     pressure_1au_n_m2: float) -> np.ndarray:
    """Force (N) on a flat plate; `sun_vector_m` from the plate to the Sun (m), `normal` a unit
    vector (either face), both in the same frame."""
    s = np.asarray(sun_vector_m, dtype=float)
    r = float(np.linalg.norm(s))
    s_hat = s / r
    n = np.asarray(normal, dtype=float)
    cos_t = float(n @ s_hat)
    if cos_t < 0.0:
        n, cos_t = -n, -cos_t
    p = pressure_1au_n_m2 * (AU_M / r) ** 2
    force: np.ndarray = -p * area_m2 * cos_t * ((1.0 - specular) * s_hat + 2.0 * (specular * cos_t + diffuse / 3.0) * n)
    return force


def plate_acceleration(sx: float, sy: float, sz: float, nx: float, ny: float, nz: float,
                       k_area_over_mass: float, specular: float, diffuse: float) -> tuple[float, float, float]:
    """Plain-float flat-plate acceleration for the integrator's inner loop: (sx, sy, sz) from the
    plate to the Sun (m), (nx, ny, nz) unit normal, k = P_1au·au²·A/m (N·m²/kg). Same formula as
    `flat_plate_force`."""
    r2 = sx * sx + sy * sy + sz * sz
    r = math.sqrt(r2)
    sx, sy, sz = sx / r, sy / r, sz / r
    c = nx * sx + ny * sy + nz * sz
    if c < 0.0:
        nx, ny, nz, c = -nx, -ny, -nz, -c
    p = k_area_over_mass / r2 * c
    a = 1.0 - specular
    b = 2.0 * (specular * c + diffuse / 3.0)
    return (-p * (a * sx + b * nx), -p * (a * sy + b * ny), -p * (a * sz + b * nz))


def cannonball_acceleration(sun_vectors_m: np.ndarray, area_to_mass_m2_kg: float, cr: float,
                            pressure_1au_n_m2: float) -> np.ndarray:
    """Telescope SRP acceleration (m/s²), (N, 3), for vectors (N, 3) from the telescope to the Sun."""
    s = np.asarray(sun_vectors_m, dtype=float)
    r = np.linalg.norm(s, axis=-1, keepdims=True)
    acceleration: np.ndarray = -cr * area_to_mass_m2_kg * pressure_1au_n_m2 * (AU_M / r) ** 2 * s / r
    return acceleration
