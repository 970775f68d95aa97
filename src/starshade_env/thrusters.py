"""Thruster execution truth model: command validation, per-burn errors, and the exact impulse
of each thruster over its actual on-time while the body keeps rotating.

Per burn (one command) the Generator draws, in this order: the command-to-thrust delay
delay_s + N(0, σ_delay²) (common to all thrusters), 16 magnitude variations N(0, σ_m²) and
16 × 2 direction tilts N(0, σ_a²) applied with `spacecraft.tilted_directions` on top of the
per-run biased directions. Thruster i then fires from start to start + on_time_i with force
F_i = force_n·(1 + bias_i)·(1 + variation_i), unless its commanded on-time is below the true
minimum on-time (then it does not fire at all).

Impulse: with R(τ) the attitude (B -> F) and m(τ) the mass, decreasing linearly while thrusters
fire, the thrust acceleration a(τ) = R(τ)·Σ_active F_i u_i / m(τ) is integrated between the
breakpoints (thruster starts/ends, step ends) with 6-point Gauss-Legendre quadrature, exact to
rounding for the ≤ 6°/s rotation over ≤ 1 s. Over a step [t0, t1] this gives
Δv = ∫ a dτ and Δr = ∫ (t1 − τ) a dτ, added to the coasting RK4 step (operator splitting: the
neglected coupling through the tidal gradient, ~5e-13 s⁻² × 1 cm, is ~1e-14 m/s).
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from starshade_msgs_py.spacecraft import G0, tilted_directions
from starshade_msgs_py.types import N_THRUSTERS

from .attitude import PrescribedAttitude
from .config import EnvConfig

_GL_X, _GL_W = np.polynomial.legendre.leggauss(6)


@dataclass
class Burn:
    """One scheduled burn: true forces (N), body-frame unit directions, on-times (s; 0 = does
    not fire), start time (s of sim time); accumulates the realised Δv (F) and propellant."""
    command_s: float
    start_s: float
    on_times: np.ndarray
    forces: np.ndarray
    directions: np.ndarray
    mass_flow: np.ndarray            # kg/s per thruster while firing
    delta_v: np.ndarray = field(default_factory=lambda: np.zeros(3))
    propellant_kg: float = 0.0

    @property
    def end_s(self) -> float:
        """End of the firing, seconds after the command tick."""
        return self.start_s + float(self.on_times.max())

    @property
    def total_propellant_kg(self) -> float:
        """Σ F_i·t_i/(Isp·g0): what the whole burn consumes."""
        return float(self.mass_flow @ self.on_times)


class ThrusterModel:
    """Validates commands, draws per-burn errors, integrates burns."""

    def __init__(self, config: EnvConfig):
        self.cfg = config
        self.base_forces = np.array(config.true_force_n)
        self.base_directions = np.array(config.true_directions)
        self.isp_g0 = config.layout.isp_s * G0

    def check(self, on_times: ArrayLike) -> str | None:
        """Reason to reject a command's on-times, or None if acceptable."""
        t = np.asarray(on_times, dtype=float)
        if t.shape != (N_THRUSTERS,):
            return f'expected {N_THRUSTERS} on-times, got shape {t.shape}'
        if not np.count_nonzero(t):
            return None         # all zero (NaN counts as non-zero): the command of nearly every tick
        if not np.all(np.isfinite(t)):
            return 'non-finite on-time'
        if np.any(t < 0.0):
            return 'negative on-time'
        if np.any(t > self.cfg.max_on_time_s):
            return f'on-time above the maximum {self.cfg.max_on_time_s} s'
        return None

    def schedule(self, command_s: float, on_times: ArrayLike, rng: np.random.Generator) -> Burn | None:
        """Draw the per-burn errors for a validated command; None if no thruster fires."""
        cfg = self.cfg
        delay = cfg.delay_s + cfg.delay_sigma_s * rng.standard_normal()
        magnitude = 1.0 + cfg.magnitude_variation_sigma * rng.standard_normal(N_THRUSTERS)
        tilts = cfg.angle_variation_sigma_rad * rng.standard_normal((N_THRUSTERS, 2))
        t = np.asarray(on_times, dtype=float)
        fires = t >= cfg.min_on_time_s
        if not np.any(fires):
            return None
        on = np.where(fires, t, 0.0)
        forces = self.base_forces * magnitude
        return Burn(command_s=command_s, start_s=command_s + max(delay, 0.0), on_times=on, forces=forces,
                    directions=tilted_directions(self.base_directions, tilts),
                    mass_flow=np.where(fires, forces / self.isp_g0, 0.0))

    @staticmethod
    def integrate(burns: list[Burn], t0: float, t1: float, attitude: PrescribedAttitude,
                  mass_kg: float) -> tuple[np.ndarray, np.ndarray, float]:
        """Thrust of `burns` inside [t0, t1]: (Δv (3,) at t1, Δr (3,) at t1, propellant kg), both
        in F. Each burn's own Δv and propellant are accumulated on it."""
        dv_total, dr_total, used = np.zeros(3), np.zeros(3), 0.0
        starts = np.concatenate([b.start_s + np.zeros(N_THRUSTERS) for b in burns])
        ends = np.concatenate([b.start_s + b.on_times for b in burns])
        firing = np.concatenate([b.on_times > 0.0 for b in burns])
        flows = np.concatenate([b.mass_flow for b in burns])
        cuts = np.unique(np.clip(np.concatenate([[t0, t1], starts[firing], ends[firing]]), t0, t1))
        m = mass_kg
        for a, b in itertools.pairwise(cuts):
            if b - a <= 0.0:
                continue
            mid = 0.5 * (a + b)
            active = firing & (starts < mid) & (ends > mid)
            if not np.any(active):
                continue
            half = 0.5 * (b - a)
            tau = mid + half * _GL_X
            rot = attitude.matrices(tau)                        # (6, 3, 3)
            mdot = float(flows[active].sum())
            inv_m = 1.0 / (m - mdot * (tau - a))
            for k, burn in enumerate(burns):
                act = active[k * N_THRUSTERS:(k + 1) * N_THRUSTERS]
                if not np.any(act):
                    continue
                f_body = burn.forces[act] @ burn.directions[act]
                acc = (rot @ f_body) * inv_m[:, None]           # (6, 3) m/s² in F
                dv = half * (_GL_W @ acc)
                dr = half * ((_GL_W * (t1 - tau)) @ acc)
                burn.delta_v += dv
                burn.propellant_kg += float(burn.mass_flow[act].sum()) * (b - a)
                dv_total += dv
                dr_total += dr
            used += mdot * (b - a)
            m -= mdot * (b - a)
        return dv_total, dr_total, used
