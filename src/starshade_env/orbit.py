"""Telescope orbit: a linear CR3BP Lissajous about Sun-(Earth+Moon) L2, converted to inertial at
the epoch and then propagated in the full DE421 point-mass field plus telescope SRP.

Rotating frame at the epoch (instantaneous, from DE421): x̂ from the Sun to the Earth-Moon
barycentre (EMB), ẑ along the EMB's orbital angular momentum about the Sun, ŷ = ẑ × x̂. L2 lies at
(1 + γ)·R from the Sun, R the Sun-EMB vector, γ from the CR3BP quintic with
μ = GM_EMB/(GM_Sun + GM_EMB). Linear solution about L2 (Richardson 1980), n = |R × V|/|R|²:

    x = −A_x cos(ω_p n t + φ),   y = κ A_x sin(ω_p n t + φ),   z = A_z sin(ν n t + ψ)

with c2 = μ/γ³ + (1−μ)/(1+γ)³, ω_p² = (2 − c2 + √(9c2² − 8c2))/2, κ = (ω_p² + 1 + 2c2)/(2ω_p),
ν = √c2. Phase φ = 0 puts the telescope on the Sun-Earth line at its closest to Earth (γR − A_x).
The inertial velocity adds the frame's rotation n ẑ × δ and the L2 point's own velocity
(1 + γ)·V (so the frame also pulsates with the EMB's distance). The linear solution is only a
representative initial state: the ephemeris propagation that follows is the truth.

Propagation: scipy DOP853 (rtol 1e-12) with dense output, in chunks of `chunk_s`, on demand.
"""
from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from .ephemeris import (
    GM,
    GM_EARTH_MOON,
    GM_SUN,
    SUN,
    EphemerisTable,
    direct_states,
    earth_moon_barycentre_state,
    shared_table,
)
from .srp import cannonball_acceleration


def l2_gamma(mu: float) -> float:
    """Distance of L2 beyond the secondary in units of the primary-secondary distance."""
    g: float = (mu / 3.0) ** (1.0 / 3.0)
    for _ in range(50):
        f = g ** 5 + (3 - mu) * g ** 4 + (3 - 2 * mu) * g ** 3 - mu * g ** 2 - 2 * mu * g - mu
        df = 5 * g ** 4 + 4 * (3 - mu) * g ** 3 + 3 * (3 - 2 * mu) * g ** 2 - 2 * mu * g - 2 * mu
        step = f / df
        g -= step
        if abs(step) < 1e-16:
            break
    return g


def lissajous_constants(mu: float) -> dict[str, float]:
    """γ, c2, in-plane frequency ω_p, κ and out-of-plane frequency ν (units of n) at L2."""
    gamma = l2_gamma(mu)
    c2 = mu / gamma ** 3 + (1 - mu) / (1 + gamma) ** 3
    wp = math.sqrt((2 - c2 + math.sqrt(9 * c2 * c2 - 8 * c2)) / 2)
    kappa = (wp * wp + 1 + 2 * c2) / (2 * wp)
    return {'gamma': gamma, 'c2': c2, 'omega_p': wp, 'kappa': kappa, 'nu': math.sqrt(c2)}


def rotating_frame(epoch_tdb_jd: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(axes, R, V, sun_state) at the epoch: axes rows x̂, ŷ, ẑ of the Sun-EMB rotating frame in
    ICRF; R, V the Sun->EMB position (m) and velocity (m/s); sun_state (r, v) barycentric."""
    emb_r, emb_v = earth_moon_barycentre_state(epoch_tdb_jd, 0.0)
    p, v = direct_states(epoch_tdb_jd, np.array([0.0]))
    sun_r, sun_v = p[0, SUN], v[0, SUN]
    rr, vv = emb_r - sun_r, emb_v - sun_v
    x = rr / np.linalg.norm(rr)
    z = np.cross(rr, vv)
    z /= np.linalg.norm(z)
    return np.array([x, np.cross(z, x), z]), rr, vv, np.array([sun_r, sun_v])


def lissajous_initial_state(epoch_tdb_jd: float, ax_m: float, az_m: float, inplane_phase_rad: float,
                            outofplane_phase_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Barycentric ICRF position (m) and velocity (m/s) of the telescope at the epoch."""
    axes, rr, vv, (sun_r, sun_v) = rotating_frame(epoch_tdb_jd)
    mu = GM_EARTH_MOON / (GM_SUN + GM_EARTH_MOON)
    c = lissajous_constants(mu)
    n = float(np.linalg.norm(np.cross(rr, vv)) / (rr @ rr))
    ph, ps = inplane_phase_rad, outofplane_phase_rad
    wp, k, nu = c['omega_p'], c['kappa'], c['nu']
    d_rot = np.array([-ax_m * math.cos(ph), k * ax_m * math.sin(ph), az_m * math.sin(ps)])
    dv_rot = n * np.array([ax_m * wp * math.sin(ph), k * ax_m * wp * math.cos(ph), az_m * nu * math.cos(ps)])
    omega = n * axes[2]
    d = axes.T @ d_rot
    r = sun_r + (1 + c['gamma']) * rr + d
    v = sun_v + (1 + c['gamma']) * vv + axes.T @ dv_rot + np.cross(omega, d)
    return r, v


def point_mass_acceleration(r: np.ndarray, body_positions: np.ndarray) -> np.ndarray:
    """Σ −GM_j (r − r_j)/|r − r_j|³ (m/s²) for a position r (3,) and body positions (n_bodies, 3)."""
    d = r - body_positions
    inv3 = np.sum(d * d, axis=1) ** -1.5
    accel: np.ndarray = -(GM * inv3) @ d
    return accel


class TelescopeOrbit:
    """The telescope's barycentric trajectory, integrated chunk by chunk when first needed."""

    def __init__(self, table: EphemerisTable, r0: np.ndarray, v0: np.ndarray, area_to_mass_m2_kg: float,
                 srp_coefficient: float, pressure_1au_n_m2: float, chunk_s: float = 3600.0):
        self.table = table
        self.chunk_s = float(chunk_s)
        self._srp = (float(area_to_mass_m2_kg), float(srp_coefficient), float(pressure_1au_n_m2))
        self._chunks: list[Any] = []            # dense outputs (scipy OdeSolution) of chunks 0, 1, ...
        self._next_state = np.concatenate([r0, v0]).astype(float)

    def srp_acceleration(self, sun_vectors_m: np.ndarray) -> np.ndarray:
        """Telescope SRP (m/s²) for vectors (N, 3) from the telescope to the Sun."""
        return cannonball_acceleration(sun_vectors_m, *self._srp)

    def acceleration(self, t_s: float, r: np.ndarray) -> np.ndarray:
        """Gravity of all bodies plus SRP at barycentric position r (m/s²)."""
        bodies = self.table.positions(t_s)
        accel: np.ndarray = point_mass_acceleration(r, bodies) + self.srp_acceleration((bodies[SUN] - r)[None])[0]
        return accel

    def _rhs(self, t: float, y: np.ndarray) -> np.ndarray:
        return np.concatenate([y[3:], self.acceleration(t, y[:3])])

    def _chunk(self, j: int) -> Any:
        while len(self._chunks) <= j:
            t0 = len(self._chunks) * self.chunk_s
            sol = solve_ivp(self._rhs, (t0, t0 + self.chunk_s), self._next_state, method='DOP853',
                            rtol=1e-12, atol=1e-6, dense_output=True)
            if not sol.success:
                raise RuntimeError(f'telescope propagation failed: {sol.message}')
            self._chunks.append(sol.sol)
            self._next_state = sol.y[:, -1]
        return self._chunks[j]

    def states(self, t_s: np.ndarray) -> np.ndarray:
        """Telescope state (N, 6): barycentric ICRF position (m) and velocity (m/s) at times t ≥ 0
        that lie in one chunk [j·chunk, (j+1)·chunk]."""
        t = np.asarray(t_s, dtype=float)
        j = int(min(t.min() // self.chunk_s, max(0.0, (t.max() - 1e-9) // self.chunk_s)))
        states: np.ndarray = self._chunk(j)(t).T
        return states



def shared_orbit(epoch_tdb_jd: float, ephemeris_step_s: float, r0: np.ndarray, v0: np.ndarray,
                 area_to_mass_m2_kg: float, srp_coefficient: float, pressure_1au_n_m2: float,
                 chunk_s: float = 3600.0) -> TelescopeOrbit:
    """The telescope orbit for the whole process from (r0, v0) at the epoch in the field of
    `shared_table(epoch_tdb_jd, ephemeris_step_s)`, shared by every environment built with the
    same values, so that a Monte Carlo worker integrates each chunk once for all its runs.

    Sharing cannot change a run: chunk j is integrated from chunk j − 1's end state alone,
    whichever run first needed it.
    """
    return _shared_orbit(float(epoch_tdb_jd), float(ephemeris_step_s), tuple(map(float, r0)), tuple(map(float, v0)),
                         float(area_to_mass_m2_kg), float(srp_coefficient), float(pressure_1au_n_m2), float(chunk_s))


@lru_cache(maxsize=8)
def _shared_orbit(epoch_tdb_jd: float, ephemeris_step_s: float, r0: tuple[float, ...], v0: tuple[float, ...],
                  area_to_mass_m2_kg: float, srp_coefficient: float, pressure_1au_n_m2: float,
                  chunk_s: float) -> TelescopeOrbit:
    return TelescopeOrbit(shared_table(epoch_tdb_jd, ephemeris_step_s), np.array(r0), np.array(v0),
                          area_to_mass_m2_kg, srp_coefficient, pressure_1au_n_m2, chunk_s)
