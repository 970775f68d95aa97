"""Two-axis disk deadbanding (docs/design.md section 6; developed for S5, seed 000) with longitudinal rate damping.

Nondimensional targeting problem (`plan_drift`): lengths / R (targeting radius), time / √(R/a),
velocities / √(aR), axes rotated so that the lateral acceleration is (0, −1); the well is (0, −1).
From p0 find v0 so that p(t) = p0 + v0 t − ½t²ŷ touches the unit circle tangentially at one point q
(angle φ from the top) and then reaches the well. Solution by working outward from q:
- q → well: the velocity at q is tangential, u = s(cos φ, −sin φ); reaching (0, −1) gives
  s·τ = −tan φ and τ² = 2(1 + 1/cos φ) (τ = time from q to the well).
- q ← p0 (backward, time σ): p0 = q − uσ − ½σ²ŷ. Eliminating s and σ gives, in t = tan(φ/2),
      (x0² − 2(1+y0)) t⁴ + 2(x0² + 1 + y0) t² − 4 x0 t + x0² = 0,
  and σ² = 2((1 − x0 sin φ)/cos φ − y0).
A root is admissible if it is real, its σ satisfies the backward equation (the quartic came from a
squared relation), and the parabola is locally inside the circle at q: its curvature there,
2cos²φ/(1 − cos φ), must be ≥ 1, i.e. cos φ ≥ ½ (tangent point within 60° of the top). A
parabola meets a circle at most 4 times (the tangency counts twice, the well once), so an
admissible trajectory from a start inside the circle never leaves it. Among admissible roots the
longest drift T = σ + τ wins. The vertical start x0 = 0 is the root t = 0 (tangent at the apex);
a start on the circle near the top is the root with σ = 0 (it starts at its own tangent point).

Starts outside the circle (the burn fires beyond the targeting radius) enter it once and then
behave as above. Where no admissible root exists (outside and above the well's level, e.g. an
outer-threshold burn on the far side), the fallback is the horizontal throw: v0 = (−x0/T, 0),
T = √(2(1 + y0)), which falls straight into the well. Its radius decreases from the start (the
longest trajectory staying within |p0| would start tangentially, and with estimation errors the
outer threshold would fire again and again) and it stays inside |p0|. The next burn, at the
well, re-targets the circle normally.
"""
from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from starshade_msgs_py.diagnostics import DiagMessage, rejection
from starshade_msgs_py.interfaces import ControlStep
from starshade_msgs_py.topics import NODE_CONTROLLER
from starshade_msgs_py.types import BurnReason, DeltaVCommand, Diagnostic, Level, StateEstimate, ns_to_s

from .config import ControllerConfig
from .longitudinal import rate_damping_dv

NAME = NODE_CONTROLLER

# cos φ ≥ ½ up to root accuracy: near a start on the circle 120° from the well the admissible
# families meet at φ = 60°, where roots cluster and lose digits. A tangent point 1e-7 beyond 60°
# leaves the circle by < 1e-7 R (70 nm at R = 0.7 m).
_COS_LIMIT = 0.5 - 1e-7
# Residual of the backward equation (nondimensional lengths) below which a root is genuine. A
# sign-flipped root of the squared relation misses by ~2σ|u|, large unless the start is next to
# its tangent point, where both give nearly the same trajectory. Near a start on the circle 120°
# from the well three roots merge (a triple root: ~1e-5 accuracy in double precision), hence
# the loose value; starts exactly on the circle get their two solutions in closed form.
_RESIDUAL_TOL = 1e-5
_ROOT_IMAG_TOL = 1e-6


class DriftPlan(NamedTuple):
    """Nondimensional solution of the targeting problem."""
    v0: np.ndarray              # (2,) initial velocity, units √(aR)
    drift_time: float           # T from p0 to the well, units √(R/a)
    tangent_point: np.ndarray   # (2,) point of tangency with the unit circle, units R (the start
                                # itself for the horizontal-throw fallback)


def _candidate(x0: float, y0: float, sin_phi: float, cos_phi: float) -> tuple[np.ndarray, float, np.ndarray] | None:
    """(v0, T, q) for tangent angle φ if it solves the problem admissibly, else None."""
    if cos_phi < _COS_LIMIT:
        return None
    half_sigma_sq = (1.0 - x0 * sin_phi) / cos_phi - y0
    if half_sigma_sq < -_RESIDUAL_TOL:
        return None
    sigma = math.sqrt(max(2.0 * half_sigma_sq, 0.0))
    tau = math.sqrt(2.0 * (1.0 + 1.0 / cos_phi))
    s = -(sin_phi / cos_phi) / tau
    ux, uy = s * cos_phi, -s * sin_phi
    # Backward equation p0 + uσ + ½σ²ŷ = q: rejects the sign-flipped roots of the squared relation.
    rx = x0 + ux * sigma - sin_phi
    ry = y0 + uy * sigma + 0.5 * sigma * sigma - cos_phi
    if math.hypot(rx, ry) > _RESIDUAL_TOL:
        return None
    return np.array([ux, uy + sigma]), sigma + tau, np.array([sin_phi, cos_phi])


def _polish(coeffs: list[float], t: float) -> float:
    """Newton iterations on the polynomial (highest power first): np.roots loses digits where
    roots cluster (near-multiple roots); Newton converges there too, if only linearly."""
    for _ in range(60):
        p, dp = 0.0, 0.0
        for c in coeffs:
            dp = dp * t + p
            p = p * t + c
        if dp == 0.0:
            break
        step = p / dp
        t -= step
        if abs(step) <= 1e-15 * max(1.0, abs(t)):
            break
    return t


def _solve_unit(x0: float, y0: float) -> DriftPlan | None:
    coeffs = [x0 * x0 - 2.0 * (1.0 + y0), 0.0, 2.0 * (x0 * x0 + 1.0 + y0), -4.0 * x0, x0 * x0]
    scale = max(abs(c) for c in coeffs)
    best = None
    # The apex-tangent root t = 0 (x0 = 0) is always tried: at the well every coefficient vanishes.
    candidates = [(0.0, 1.0)]
    r0 = math.hypot(x0, y0)
    if abs(r0 - 1.0) <= 1e-12:
        # On the circle at signed angle β from the top: tangent at (π − |β|)/2 from the top on the
        # start's side (the closed form of docs/design.md section 6: α/2 with α = π − |β| from the well), or the start
        # is its own tangent point.
        beta = math.atan2(x0, y0)
        half = math.copysign(0.5 * (math.pi - abs(beta)), beta)
        # These are the quartic's admissible roots there; the numerical ones would only add
        # copies degraded by the triple root at 120°.
        candidates += [(math.sin(half), math.cos(half)), (x0 / r0, y0 / r0)]
    elif scale > 0.0:
        # Leading coefficients that vanish relative to the rest (start at or near the well) are
        # dropped so that np.roots does not manufacture huge spurious roots.
        while abs(coeffs[0]) <= 1e-14 * scale:
            coeffs = coeffs[1:]
        if len(coeffs) > 1:
            for r in np.roots(coeffs):
                if abs(r.imag) > _ROOT_IMAG_TOL * max(1.0, abs(r.real)):
                    continue
                t = _polish(coeffs, float(r.real))
                d = 1.0 + t * t
                candidates.append((2.0 * t / d, (1.0 - t * t) / d))
    for sin_phi, cos_phi in candidates:
        c = _candidate(x0, y0, sin_phi, cos_phi)
        if c is not None and (best is None or c[1] > best[1]):
            best = c
    return None if best is None else DriftPlan(*best)


def plan_drift(p0_nd: ArrayLike) -> DriftPlan:
    """Solve the nondimensional targeting problem from start p0_nd = (x0, y0) (acceleration (0, −1),
    well (0, −1), unit targeting circle). Returns the initial velocity, drift time to the well and
    tangent point. Starts with no admissible solution (outside the circle, above the well's level)
    get the horizontal throw into the well (module docstring); their "tangent point" is the start,
    the trajectory's outermost point."""
    x0, y0 = (float(c) for c in np.asarray(p0_nd, dtype=float)[:2])
    plan = _solve_unit(x0, y0)
    if plan is not None:
        return plan
    # Every start inside the circle or below the well's level has an admissible root (dense
    # sweeps in the tests), so here 1 + y0 > 0.
    T = math.sqrt(2.0 * max(1.0 + y0, 1e-12))
    return DriftPlan(np.array([-x0 / T, 0.0]), T, np.array([x0, y0]))


def trajectory_nd(p0_nd: ArrayLike, v0_nd: ArrayLike, t_nd: ArrayLike) -> np.ndarray:
    """Nondimensional positions p0 + v0 t − ½t²ŷ at times t_nd (array) → (n, 2)."""
    t = np.asarray(t_nd, dtype=float)[:, None]
    p: np.ndarray = np.asarray(p0_nd, float) + np.asarray(v0_nd, float) * t - 0.5 * t * t * np.array([0.0, 1.0])
    return p


class DeadbandController:
    """Lateral disk deadband + longitudinal rate damping. One `step` per 1 s tick.

    Δv calibration (`calibration.enabled`, an addition beyond the seeds, off by default; the seeds
    call it future work): the realised Δv differs from the command mostly by a per-run factor (on-board
    mass knowledge 50 kg 3σ ≈ 4 %, plus thrust magnitude biases), which makes every drift too
    long or too short by the same amount. `calibration.delay_s` after a burn's thrust start the
    realised lateral Δv is measured from the estimate, v(t) − a·(t − t_b) − v_before, and the
    running scale `dv_scale` (realised / sent) updated; commands are sent as planned / dv_scale.
    A burn before the measurement is due cancels it. With calibration on, every change of that
    state (a burn, a measurement) is published as a `state` event, from which `restore` resumes
    a restarted controller."""

    def __init__(self, config: ControllerConfig):
        self.config = config
        self._last_burn_s = -math.inf
        self.dv_scale = 1.0
        self.rejected_total = 0
        # (thrust start s, lateral velocity before the burn at thrust start, lateral Δv sent)
        self._calibrating: tuple[float, np.ndarray, np.ndarray] | None = None

    def step(self, estimate: StateEstimate) -> ControlStep:
        """Decide on a burn from the estimate at tick time `estimate.stamp_ns` (frame F).

        Returns the command (stamp = estimate stamp; Δv in F, m/s, to realise one command delay
        later; zero = no burn), the reason, and diagnostics ('burn' when firing)."""
        cfg = self.config
        stamp = estimate.stamp_ns
        p, v, a = estimate.position, estimate.velocity, estimate.acceleration
        # Plain floats: the no-burn path runs every tick and numpy scalar overhead dominates here.
        px, py, pz = np.asarray(p, float).tolist()
        vx, vy, vz = np.asarray(v, float).tolist()
        ax, ay, az = np.asarray(a, float).tolist()
        zero = DeltaVCommand(stamp, np.zeros(3))
        if not all(map(math.isfinite, (px, py, pz, vx, vy, vz, ax, ay, az))):
            self.rejected_total += 1
            return ControlStep(zero, BurnReason.NONE, [Diagnostic(
                stamp, Level.ERROR, NAME, rejection('/gnc/estimate', 'non-finite'),
                {'topic': '/gnc/estimate', 'reason': 'non-finite',
                 'rejected_total': str(self.rejected_total)})])
        t_s = ns_to_s(stamp)
        cal = self._calibrating
        measured: list[Diagnostic] = []
        if cal is not None and t_s >= cal[0] + cfg.calibration_delay_s:
            self._calibrate(t_s, vx, vy, ax, ay)
            measured.append(self.state_diagnostic(stamp))
        # State at thrust time (constant acceleration over the command delay).
        d = cfg.command_delay_s
        px += vx * d + 0.5 * ax * d * d
        py += vy * d + 0.5 * ay * d * d
        vx += ax * d
        vy += ay * d
        vz += az * d
        r = math.hypot(px, py)
        outward = px * vx + py * vy > 0.0
        if outward and r > cfg.outer_threshold_m:
            reason = BurnReason.OUTER
        elif outward and r > cfg.inner_threshold_m and px * ax + py * ay > 0.0:
            reason = BurnReason.INNER
        else:
            return ControlStep(zero, BurnReason.NONE, measured)
        if not cfg.enabled or t_s - self._last_burn_s < cfg.min_burn_interval_s:
            return ControlStep(zero, BurnReason.NONE, measured)

        v_before = np.array([vx, vy])
        v0, drift_s = self.plan_lateral(np.array([px, py]), np.array([ax, ay]))
        dv_lat = (v0 - v_before) / self.dv_scale
        lat = float(np.hypot(dv_lat[0], dv_lat[1]))
        dv_z = rate_damping_dv(vz, lat, cfg.rate_deadzone_mps, cfg.longitudinal_cap_fraction)
        self._last_burn_s = t_s
        self._calibrating = (t_s + d, v_before, dv_lat) if cfg.calibration_enabled else None
        cmd = DeltaVCommand(stamp, np.array([dv_lat[0], dv_lat[1], dv_z]))
        state = [self.state_diagnostic(stamp)] if cfg.calibration_enabled else []
        diag = Diagnostic(stamp, Level.OK, NAME, DiagMessage.BURN, {
            'reason': 'inner' if reason == BurnReason.INNER else 'outer',
            'lateral_dv_mps': f'{lat:.9g}',
            'longitudinal_dv_mps': f'{dv_z:.9g}',
            'radius_m': f'{r:.6g}',
            'planned_drift_s': f'{drift_s:.6g}',
            'dv_scale': f'{self.dv_scale:.6g}',
        })
        return ControlStep(cmd, reason, [*measured, diag, *state])

    def state_diagnostic(self, stamp_ns: int) -> Diagnostic:
        """The controller's `state` event: the time of its last burn, its Δv scale and the
        calibration it has pending (JSON [thrust start s, v_before x, y, sent Δv x, y] or null),
        full float precision."""
        cal = self._calibrating
        pending = None if cal is None else [cal[0], *map(float, cal[1]), *map(float, cal[2])]
        return Diagnostic(stamp_ns, Level.OK, NAME, DiagMessage.STATE, {
            'last_burn_s': json.dumps(self._last_burn_s if math.isfinite(self._last_burn_s) else None),
            'dv_scale': json.dumps(self.dv_scale), 'calibrating': json.dumps(pending)})

    def restore(self, state: Mapping[str, str]) -> None:
        """Resume after a restart from what the graph last published: the values of the last
        `state` event, or of the last `burn` diagnostic alone (`last_burn_s`: its time; the seeds'
        controller has no other state).

        Parameters
        ----------
        state : mapping of str to str
            `last_burn_s` (JSON number or null), and optionally `dv_scale` (JSON number) and
            `calibrating` (JSON list of 5 numbers or null), as `state_diagnostic` writes them.

        Raises
        ------
        ValueError
            If a value is not finite or the pending calibration is not 5 numbers.
        """
        last = json.loads(state.get('last_burn_s', 'null'))
        scale = float(json.loads(state.get('dv_scale', '1.0')))
        pending = json.loads(state.get('calibrating', 'null'))
        values = [scale] + ([] if last is None else [float(last)]) + ([] if pending is None else list(pending))
        if not all(math.isfinite(float(v)) for v in values) or (pending is not None and len(pending) != 5):
            raise ValueError(f'not a controller state: {dict(state)}')
        self._last_burn_s = -math.inf if last is None else float(last)
        self.dv_scale = scale
        self._calibrating = None if pending is None else (
            float(pending[0]), np.array(pending[1:3], dtype=float), np.array(pending[3:5], dtype=float))

    def _calibrate(self, t_s: float, vx: float, vy: float, ax: float, ay: float) -> None:
        """Measure the realised/sent ratio of the pending burn along its direction and update
        the running scale (implausible ratios are ignored, the scale stays within bounds)."""
        cfg = self.config
        assert self._calibrating is not None, 'called only while a calibration is pending'
        t_b, v_before, sent = self._calibrating
        self._calibrating = None
        dt = t_s - t_b
        realised = np.array([vx - ax * dt, vy - ay * dt]) - v_before
        ratio = float(realised @ sent / (sent @ sent))
        lim = cfg.calibration_max_error
        if abs(ratio - 1.0) <= lim:
            scale = self.dv_scale + cfg.calibration_gain * (ratio - self.dv_scale)
            self.dv_scale = min(max(scale, 1.0 - lim), 1.0 + lim)

    def plan_lateral(self, p_lat: np.ndarray, a_lat: np.ndarray) -> tuple[np.ndarray, float]:
        """Lateral velocity (m/s, F x/y) to give at lateral position p_lat (m) under lateral
        acceleration a_lat (m/s²), and the planned drift time (s) to the well."""
        cfg = self.config
        R = cfg.targeting_radius_m
        amag = float(np.hypot(a_lat[0], a_lat[1]))
        if amag > 0.0:
            down = a_lat / amag
        else:
            # No acceleration knowledge at all: treat the current direction as "down", so the
            # well is the nearest boundary point.
            rp = float(np.hypot(p_lat[0], p_lat[1]))
            down = p_lat / rp if rp > 0.0 else np.array([0.0, -1.0])
        amag = max(amag, cfg.min_accel_mps2)
        up = -down
        side = np.array([up[1], -up[0]])           # x' axis: (x', y'=up) right-handed
        p_nd = np.array([p_lat @ side, p_lat @ up]) / R
        plan = plan_drift(p_nd)
        vscale = math.sqrt(amag * R)
        v0 = vscale * (plan.v0[0] * side + plan.v0[1] * up)
        return v0, plan.drift_time * math.sqrt(R / amag)
