"""Starshade dynamics relative to the telescope (Encke formulation) in the formation frame F.

For every body j with d_j = r_tel − r_j (body -> telescope) and ρ the starshade position relative
to the telescope, the differential gravity is written without cancellation (Battin, An
Introduction to the Mathematics and Methods of Astrodynamics, sec. 8.4):

    δa_j = −GM_j/|d_j + ρ|³ · (ρ − f(q)·d_j),   q = ρ·(ρ + 2 d_j)/|d_j|²,
    f(q) = (1 + q)^{3/2} − 1 = q (3 + 3q + q²)/(1 + (1 + q)^{3/2})

so a 1e-16 relative rounding in d_j (≈ 0.1 mm at the Sun) costs ~1e-16 of δa, not ~1e-5.
The non-thrust relative acceleration is Σ_j δa_j + a_SRP,starshade(ρ, attitude, mass) −
a_SRP,telescope.

Tables: the body vectors d_j (in F), 1/|d_j|², GM_j/|d_j|³, the telescope SRP and the plate
normal are tabulated every 0.5 s (the RK4 stage times of the 1 s step), one chunk of the run at a
time, so the 1 s step only reads plain floats. Each grid row is flat:
[d_x, d_y, d_z, 1/|d|², GM/|d|³] × n_bodies, a_tel_srp (3), plate normal (3).
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .srp import plate_acceleration

ROW_BODY = 5
State = tuple[float, float, float, float, float, float]   # x, y, z, vx, vy, vz in F (m, m/s)


def battin_f(q: np.ndarray) -> np.ndarray:
    """(1 + q)^{3/2} − 1 without cancellation for small q."""
    s = (1.0 + q) ** 1.5
    f: np.ndarray = q * (3.0 + q * (3.0 + q)) / (1.0 + s)
    return f


def differential_gravity(d: np.ndarray, rho: np.ndarray, gm: np.ndarray) -> np.ndarray:
    """Per-body differential gravity (n_bodies, 3) (m/s²) for body->telescope vectors d
    (n_bodies, 3) (m), relative position rho (3,) (m), gravitational parameters gm (m³/s²)."""
    rho = np.asarray(rho, dtype=float)
    dd = np.sum(d * d, axis=1)
    q = (2.0 * (d @ rho) + rho @ rho) / dd
    s = (1.0 + q) ** 1.5
    coef = gm / (dd ** 1.5 * s)
    accel: np.ndarray = -coef[:, None] * (rho[None, :] - battin_f(q)[:, None] * d)
    return accel


def pack_rows(d_f: np.ndarray, gm: np.ndarray, tel_srp_f: np.ndarray, normals_f: np.ndarray) -> np.ndarray:
    """Grid rows (N, 5·n_bodies + 6) from d_j in F (N, n_bodies, 3), gm (n_bodies,), telescope
    SRP acceleration in F (N, 3) and plate normals in F (N, 3)."""
    dd = np.sum(d_f * d_f, axis=2)
    body = np.concatenate([d_f, (1.0 / dd)[..., None], (gm / dd ** 1.5)[..., None]], axis=2)
    return np.concatenate([body.reshape(len(d_f), -1), tel_srp_f, normals_f], axis=1)


class RelativeAccel:
    """Non-thrust relative acceleration from one grid row, in plain floats (the hot path)."""

    def __init__(self, n_bodies: int, sun_index: int, specular: float, diffuse: float):
        self.n = n_bodies * ROW_BODY
        self.sun = sun_index * ROW_BODY
        self.specular = specular
        self.diffuse = diffuse

    def __call__(self, row: Sequence[float], x: float, y: float, z: float, k_plate: float) -> tuple[float, float, float]:
        """row: one flat grid row (list of floats); (x, y, z) relative position in F (m);
        k_plate = P_1au·au²·A/m of the starshade (N·m²/kg). Returns (m/s²) in F."""
        rr = x * x + y * y + z * z
        ax = ay = az = 0.0
        # five at a time from one iterator: cheaper than slicing the row per body
        bodies = iter(row[:self.n])
        for dx, dy, dz, inv_dd, gm_d3 in zip(bodies, bodies, bodies, bodies, bodies):
            q = (2.0 * (dx * x + dy * y + dz * z) + rr) * inv_dd
            s = (1.0 + q) ** 1.5
            f = q * (3.0 + q * (3.0 + q)) / (1.0 + s)
            c = gm_d3 / s
            ax += c * (f * dx - x)
            ay += c * (f * dy - y)
            az += c * (f * dz - z)
        n = self.n
        j = self.sun
        # plate -> Sun = −(d_sun + ρ)
        px, py, pz = plate_acceleration(-(row[j] + x), -(row[j + 1] + y), -(row[j + 2] + z),
                                        row[n + 3], row[n + 4], row[n + 5], k_plate, self.specular, self.diffuse)
        return ax + px - row[n], ay + py - row[n + 1], az + pz - row[n + 2]

    def rk4(self, rows: Sequence[Sequence[float]], state: Sequence[float], k_plate: float,
            a1: tuple[float, float, float] | None = None) -> State:
        """One 1 s RK4 step of (x, y, z, vx, vy, vz) (m, m/s, F) with grid rows at (t, t+0.5, t+1);
        `a1` the acceleration at the start if already known. Returns the new state."""
        x, y, z, vx, vy, vz = state
        r0, rh, r1 = rows
        if a1 is None:
            a1 = self(r0, x, y, z, k_plate)
        a1x, a1y, a1z = a1
        a2x, a2y, a2z = self(rh, x + 0.5 * vx, y + 0.5 * vy, z + 0.5 * vz, k_plate)
        a3x, a3y, a3z = self(rh, x + 0.5 * vx + 0.25 * a1x, y + 0.5 * vy + 0.25 * a1y,
                             z + 0.5 * vz + 0.25 * a1z, k_plate)
        a4x, a4y, a4z = self(r1, x + vx + 0.5 * a2x, y + vy + 0.5 * a2y, z + vz + 0.5 * a2z, k_plate)
        s6 = 1.0 / 6.0
        return (x + vx + s6 * (a1x + a2x + a3x), y + vy + s6 * (a1y + a2y + a3y),
                z + vz + s6 * (a1z + a2z + a3z),
                vx + s6 * (a1x + 2.0 * (a2x + a3x) + a4x), vy + s6 * (a1y + 2.0 * (a2y + a3y) + a4y),
                vz + s6 * (a1z + 2.0 * (a2z + a3z) + a4z))
