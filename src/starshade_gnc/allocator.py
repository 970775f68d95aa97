"""6-DOF thrust allocation as a quadratic programme solved with OSQP (the JPL QPCAP idea,
docs/design.md section 6).

For a commanded Δv_F (frame F, m/s) find the 16 on-times t ∈ [0, t_max] (s) minimising
    |A_F t − m·Δv_B|² + (w·|A_T t|)² + c·Σt
where column i of A_F is F_i d_i (known magnitude bias and tilts applied, body frame B, N) and of
A_T is r_i × F_i d_i (N·m); m is the on-board mass (dry + known propellant − what this allocator
has commanded so far), w = `torque_weight_m` and c = `propellant_weight` (small: propellant only
chooses among exact solutions, e.g. never fires opposing thrusters). P is constant for a run, so
the problem is set up once and only q and the bounds change (warm-started).

Attitude, the seeds' way (default): like QPCAP, which "assumes (constant) attitude during burns
despite spin and thruster delay", the reference body frame is the attitude measured at the
command's tick, held through the delay and the burn; Δv_B = R(t_cmd)ᵀ Δv_F. The spin (2°/s) turns
the body by ~2° over the 1 s delay, so the realised Δv points ~2° off the command (~3 % of it
sideways), and by up to ~1° more during a burn.

With `predict_attitude` (an addition beyond the seeds) the reference frame is the attitude at
thrust start (command stamp + command delay), predicted by propagating the measured attitude with
the measured body rate (constant in B); and the turn during the burn, different for each thruster
(thruster i's impulse is F_i ∫_0^{t_i} exp([ω×]s) d_i ds ≈ F_i t_i exp([ω×] t_i/2) d_i in that
frame), is compensated: its difference δ(t) from the non-rotating model is removed by re-solving
with the target m·Δv_B − δ(t) a few times (fixed point; P stays constant, δ is ~1 % of the
target).

On-board limits: thrusters that came out with 0 < t < min_on_time are removed (upper bound 0)
and the QP re-solved until none is left; then on-times are quantized by choosing, for every
active thruster, the lower or upper multiple of the quantum (no multiple below the minimum
on-time) so that the 6-DOF residual is smallest (exhaustive over ≤ 12 active thrusters, greedy
coordinate descent beyond), not by plain rounding.
"""
from __future__ import annotations

import math

import numpy as np
import osqp
import scipy.sparse as sp
from scipy.spatial.transform import Rotation

from starshade_msgs_py.diagnostics import DiagMessage, rejection
from starshade_msgs_py.interfaces import AllocationStep
from starshade_msgs_py.spacecraft import G0, tilted_directions
from starshade_msgs_py.topics import NODE_ALLOCATOR
from starshade_msgs_py.types import N_THRUSTERS, NS_PER_S, Attitude, DeltaVCommand, Diagnostic, Level, ThrusterCommand

from .config import AllocatorConfig

NAME = NODE_ALLOCATOR
COMMAND_TOPIC = '/gnc/delta_v_cmd'
ATTITUDE_TOPIC = '/sensors/attitude'

_ACTIVE_S = 1e-7            # on-times below this out of the QP are numerically zero
_SHORT_EXHAUSTIVE = 3       # short thrusters up to which every keep/remove combination is tried
_SPIN_ITERATIONS = 3        # fixed-point passes of the in-burn rotation compensation (δ/target ~1e-2)
_EXHAUSTIVE_MAX = 12        # active thrusters up to which quantization is exhaustive (2^12 combos)
_RESIDUAL_WARN = 0.01       # relative impulse residual above which the allocation is reported WARN


def predict_attitude(attitude: Attitude, t_ns: int) -> Rotation:
    """Rotation body→F at a later time, from a measured attitude.

    Parameters
    ----------
    attitude : Attitude
        Measured quaternion body→F and body rate in B, at attitude.stamp_ns.
    t_ns : int
        Time to predict to (sim time, ns).

    Returns
    -------
    scipy.spatial.transform.Rotation
        The measured attitude propagated with its body rate held constant in B (right-multiplied:
        the rate is expressed in the body frame).
    """
    dt = (t_ns - attitude.stamp_ns) / NS_PER_S
    q = np.asarray(attitude.quaternion, dtype=float)
    return Rotation.from_quat(q) * Rotation.from_rotvec(np.asarray(attitude.body_rate, dtype=float) * dt)


class ThrustAllocator:
    """Turns Δv commands into 16 thruster on-times. One `step` per 1 s tick."""

    def __init__(self, config: AllocatorConfig):
        self.config = config
        lay = config.layout
        dirs = tilted_directions(lay.directions, config.angle_bias_known_rad)
        forces = lay.force_n * (1.0 + config.magnitude_bias_known)
        self.force_cols = (dirs * forces[:, None]).T                      # A_F (3, 16), N
        self.torque_cols = np.cross(lay.positions, dirs * forces[:, None]).T  # A_T (3, 16), N·m
        self.mass_flow = forces / (lay.isp_s * G0)                         # kg/s per thruster
        self.M = np.vstack([self.force_cols, config.torque_weight_m * self.torque_cols])
        H = 2.0 * self.M.T @ self.M
        # A small ridge makes P strictly convex (unique solution, and ADMM converges far faster on
        # this rank-6 problem); it biases the impulse by ~1e-6 relative. OSQP's tolerances of 1e-6
        # suffice because polishing then solves the identified active set exactly.
        H += 1e-6 * np.trace(H) / N_THRUSTERS * np.eye(N_THRUSTERS)
        self._u_max = np.full(N_THRUSTERS, config.max_on_time_s)
        self._zeros = np.zeros(N_THRUSTERS)
        self._solver = osqp.OSQP()
        self._solver.setup(sp.csc_matrix(np.triu(H)), np.zeros(N_THRUSTERS), sp.identity(N_THRUSTERS, format='csc'),
                           np.zeros(N_THRUSTERS), self._u_max.copy(), verbose=False, eps_abs=1e-6,
                           eps_rel=1e-6, max_iter=20000, polishing=True, warm_starting=True)
        q = config.quantization_s
        self._min_grid = math.ceil(config.min_on_time_s / q - 1e-9) * q     # shortest allowed on-time
        self._max_grid = math.floor(config.max_on_time_s / q + 1e-9) * q
        self.propellant_used_kg = 0.0
        self.rejected_total = 0
        self._patterns: dict[int, np.ndarray] = {}

    @property
    def mass_kg(self) -> float:
        """On-board mass estimate: dry + known propellant − propellant commanded so far (kg)."""
        c = self.config
        return c.dry_mass_kg + c.propellant_kg - self.propellant_used_kg

    def step(self, command: DeltaVCommand, attitude: Attitude) -> AllocationStep:
        """On-times (s) for `command` (Δv in F, to realise one command delay after its stamp),
        using the measured `attitude` (quaternion body→F, body rate in B). Zero Δv → all zero."""
        stamp = command.stamp_ns
        zero = ThrusterCommand(stamp, np.zeros(N_THRUSTERS))
        dv = np.asarray(command.delta_v, dtype=float)
        if not np.count_nonzero(dv):
            return AllocationStep(zero, [])     # all zero (NaN counts as non-zero): no burn, nearly every tick
        if not np.isfinite(dv).all():
            return AllocationStep(zero, [self._reject(stamp, COMMAND_TOPIC, 'non-finite')])
        if not command.is_burn:
            return AllocationStep(zero, [])
        mag = float(np.linalg.norm(dv))
        if mag > self.config.max_delta_v_mps:
            return AllocationStep(zero, [self._reject(stamp, COMMAND_TOPIC, f'implausible |dv| {mag:.3g} m/s')])
        quat = np.asarray(attitude.quaternion, dtype=float)
        rate = np.asarray(attitude.body_rate, dtype=float)
        if not (np.isfinite(quat).all() and np.isfinite(rate).all()) or abs(np.linalg.norm(quat) - 1.0) > 1e-3:
            return AllocationStep(zero, [self._reject(stamp, ATTITUDE_TOPIC, 'invalid attitude')])

        if self.config.predict_attitude:
            t_start = stamp + int(round(self.config.command_delay_s * NS_PER_S))
            body_to_f = predict_attitude(attitude, t_start)
        else:
            # The seeds' allocator: the body is assumed not to turn, so no in-burn compensation.
            body_to_f = Rotation.from_quat(quat)
            rate = np.zeros(3)
        target = body_to_f.inv().apply(self.mass_kg * dv)   # N·s in B
        t, ok = np.zeros(N_THRUSTERS), True
        for _ in range(_SPIN_ITERATIONS if self.config.predict_attitude else 1):
            t, ok = self._solve(target - self._spin_correction(t, rate), self._zeros, self._u_max)
            if not ok:
                break
        if ok:
            t, ok = self._enforce_min_on_time(t, target, rate)
        if not ok:
            self.rejected_total += 1
            return AllocationStep(zero, [Diagnostic(stamp, Level.ERROR, NAME, 'allocation failed: QP not solved',
                                     {'topic': COMMAND_TOPIC, 'reason': 'qp failed',
                                      'rejected_total': str(self.rejected_total)})])
        t = self._quantize(t, target - self._spin_correction(t, rate))
        propellant = float(self.mass_flow @ t)
        self.propellant_used_kg += propellant
        res_imp = self.force_cols @ t + self._spin_correction(t, rate) - target
        res_ang = self.torque_cols @ t
        duration = float(t.max()) if t.any() else 0.0
        rel = float(np.linalg.norm(res_imp) / np.linalg.norm(target))
        div = duration if duration > 0.0 else 1.0
        diag = Diagnostic(stamp, Level.OK if rel <= _RESIDUAL_WARN else Level.WARN, NAME, DiagMessage.ALLOCATION, {
            'residual_force_n': f'{np.linalg.norm(res_imp) / div:.6g}',
            'residual_torque_nm': f'{np.linalg.norm(res_ang) / div:.6g}',
            'residual_impulse_ns': f'{np.linalg.norm(res_imp):.6g}',
            'residual_angular_impulse_nms': f'{np.linalg.norm(res_ang):.6g}',
            'relative_impulse_error': f'{rel:.6g}',
            'active_thrusters': str(int(np.count_nonzero(t))),
            'burn_duration_s': f'{duration:.6g}',
            'propellant_kg': f'{propellant:.6g}',
            'mass_kg': f'{self.mass_kg:.6g}',
        })
        return AllocationStep(ThrusterCommand(stamp, t), [diag])

    # ------------------------------------------------------------------------- internals

    def _reject(self, stamp: int, topic: str, reason: str) -> Diagnostic:
        self.rejected_total += 1
        return Diagnostic(stamp, Level.ERROR, NAME, rejection(topic, reason),
                          {'topic': topic, 'reason': reason, 'rejected_total': str(self.rejected_total)})

    def _spin_correction(self, t: np.ndarray, rate: np.ndarray) -> np.ndarray:
        """δ(t) (N·s, body frame at thrust start): impulse of the on-times t with each thruster's
        direction turned by the body rotation to the middle of its own firing, minus the impulse
        of the non-rotating model."""
        if not t.any():
            return np.zeros(3)
        cols = self.force_cols.T                                       # (16, 3) F_i d_i
        turned = Rotation.from_rotvec(np.outer(0.5 * t, rate)).apply(cols)
        correction: np.ndarray = (turned - cols).T @ t
        return correction

    def _solve(self, target_b: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, bool]:
        """QP for body-frame impulse target (N·s) with per-thruster on-time bounds (s)."""
        g = np.concatenate([target_b, np.zeros(3)])
        q = -2.0 * self.M.T @ g + self.config.propellant_weight
        self._solver.update(q=q, l=lower, u=upper)
        res = self._solver.solve(raise_error=False)
        if res.info.status_val not in (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE):
            return np.zeros(N_THRUSTERS), False
        t = np.clip(np.asarray(res.x, dtype=float), lower, upper)
        t[t < _ACTIVE_S] = 0.0
        return t, bool(np.isfinite(t).all())

    def _objective(self, t: np.ndarray, target_b: np.ndarray) -> float:
        return float(self._cost(t[None], target_b)[0] + self.config.propellant_weight * t.sum())

    def _enforce_min_on_time(self, t: np.ndarray, target_b: np.ndarray,
                             rate: np.ndarray) -> tuple[np.ndarray, bool]:
        """Until no thruster is left with 0 < t < min on-time: re-solve with each short thruster
        either removed or held at the shortest allowed on-time, and keep the best. Every
        keep/remove combination is tried for up to `_SHORT_EXHAUSTIVE` short thrusters, otherwise
        all are removed or all held together. (Only removing them loses e.g. the small side
        thrust that trims a burn's direction.)"""
        lower, upper = np.zeros(N_THRUSTERS), self._u_max.copy()
        for _ in range(N_THRUSTERS):
            short = np.flatnonzero((t > 0.0) & (t < self.config.min_on_time_s))
            if short.size == 0:
                return t, True
            target = target_b - self._spin_correction(t, rate)
            if short.size <= _SHORT_EXHAUSTIVE:
                holds = [[bool(m >> i & 1) for i in range(short.size)] for m in range(2 ** short.size)]
            else:
                holds = [[False] * short.size, [True] * short.size]
            best = None
            for hold in holds:
                lo, up = lower.copy(), upper.copy()
                for i, h in zip(short, hold):
                    if h:
                        lo[i] = self._min_grid
                    else:
                        up[i] = 0.0
                ti, ok = self._solve(target, lo, up)
                if ok:
                    cost = self._objective(ti, target)
                    if best is None or cost < best[0]:
                        best = (cost, ti, lo, up)
            if best is None:
                return t, False
            _, t, lower, upper = best
        return t, True

    def _cost(self, T: np.ndarray, target_b: np.ndarray) -> np.ndarray:
        """Squared 6-DOF residual of on-time sets T (n, 16)."""
        g = np.concatenate([target_b, np.zeros(3)])
        r = T @ self.M.T - g
        cost: np.ndarray = np.einsum('ij,ij->i', r, r)
        return cost

    def _quantize(self, t: np.ndarray, target_b: np.ndarray) -> np.ndarray:
        """Multiples of the quantum, each active thruster at the grid point just below or above
        its QP value (never below the minimum on-time), minimising the residual."""
        q = self.config.quantization_s
        active = np.flatnonzero(t)
        lo = np.floor(t[active] / q + 1e-9) * q
        hi = lo + q
        lo = np.where(lo < self._min_grid, self._min_grid, lo)      # below the minimum: go up
        hi = np.where(hi > self._max_grid, self._max_grid, np.maximum(hi, lo))
        k = active.size
        if k == 0:
            return t
        if k <= _EXHAUSTIVE_MAX:
            bits = self._patterns.get(k)
            if bits is None:
                bits = ((np.arange(2 ** k)[:, None] >> np.arange(k)[None, :]) & 1).astype(bool)
                self._patterns[k] = bits
            T = np.zeros((bits.shape[0], N_THRUSTERS))
            T[:, active] = np.where(bits, hi, lo)
            out = T[int(np.argmin(self._cost(T, target_b)))]
        else:
            out = np.zeros(N_THRUSTERS)
            out[active] = np.where(t[active] - lo < hi - t[active], lo, hi)
            best = self._cost(out[None], target_b)[0]
            improved = True
            while improved:
                improved = False
                for j, i in enumerate(active):
                    trial = out.copy()
                    trial[i] = hi[j] if out[i] == lo[j] else lo[j]
                    c = self._cost(trial[None], target_b)[0]
                    if c < best:
                        out, best, improved = trial, c, True
        # Exact multiples of the quantum (floating noise from the products above removed).
        quantized: np.ndarray = np.round(out / q) * q
        return quantized
