"""Kalman filter on the starshade's relative position, velocity and non-thrust acceleration in
frame F, with a constant-acceleration model (DESIGN.md section 6), augmented internally with one
more state: the Δv scale k = realised / commanded Δv. State order [p, v, a, k]; the published
estimate is the 9-state [p, v, a] with its 9×9 covariance.

Time handling. Measurements describe the state ~1 s before they are delivered (systematic delay,
unknown to the flight software) and carry the sensor's time tag; they are processed at their
tags. The filter state therefore lives at the time of the last processed measurement (the "filter
time"), and each `step` returns a prediction of it to the tick time. A measurement tagged
- after the tick time is rejected ("time tag in the future"),
- more than `max_age_s` before the tick is rejected ("stale time tag"),
- at or before the last tag processed from the same sensor is rejected ("duplicate" / "out of
  order"),
- up to `late_tolerance_s` before the filter time (e.g. range tagged a few ms before the shear of
  the same tick, or a tag bias after a restore) is processed at the filter time: the error is at
  most speed × tolerance (≤ 2 mm lateral, ≤ 5 cm longitudinal), far below the sensor noise; it
  is not worth retrodicting,
- further before the filter time is rejected ("older than filter time").
Measurements of one tick are processed in tag order.

Burns. The controller's command of the previous tick is given to `step`; it acts at its stamp +
the nominal command delay (thrust start t_b). It is applied to the velocity as an impulse k·Δv
just after t_b: the estimate at t_b itself (the tick after the command) is still the pre-burn
state, like the truth at that instant, and includes the burn from the next tick on (the
controller's minimum burn interval, > the command delay, keeps it from commanding again
meanwhile). The on-board mass-knowledge error (50 kg 3σ, the seeds' driving error source) is a
per-run bias, the same for every burn, so it is not burn noise but the prior of k (1 ± σ_mass);
the filter learns k from the velocity change each burn really caused. The per-burn execution
errors enter as an added velocity covariance (the seeds' "different Q matrix"): along the Δv,
σ_magnitude²|Δv|²; across, σ_angle²|Δv|²; plus a floor. Measurements tagged within
[t_b − margin, t_b + window + margin] are not used (the burn is < 1 s; the margin covers the
unknown delay variation and time-tag errors); they are counted in `skipped_during_burn`, not
reported as faults.

Gating. Non-finite values or covariances, covariances that are not positive definite or absurdly
large, shear components or ranges outside plausible bounds, and innovations whose normalised
squared innovation exceeds the χ² gate are rejected, counted per topic and reported as WARN
diagnostics. A sensor rejected by the χ² gate `reopen_after` times in a row means the filter,
not the sensor, has diverged: the filter resets that sensor's axes to the initial uncertainty and
accepts the sample. The output is checked finite every tick; a non-finite result (impossible with
validated inputs) undoes that tick's updates and is reported.
"""
from __future__ import annotations

import math

import numpy as np

from starshade_msgs_py.types import (NS_PER_S, DeltaVCommand, Diagnostic, Level, RangeMeasurement,
                                     ShearMeasurement, StateEstimate)

from .config import EstimatorConfig

NAME = 'estimator'
SHEAR_TOPIC = '/sensors/shear'
RANGE_TOPIC = '/sensors/range'
COMMAND_TOPIC = '/gnc/delta_v_cmd'

_I3 = np.eye(3)
_N = 10          # filter states: p, v, a (F) and the Δv scale k (realised / commanded)
_K = 9           # index of k


def _transition_stack() -> np.ndarray:
    """(11, 200) basis B such that c @ B = [F(dt).ravel(), Q(dt).ravel()] with
    c = [1, dt, ½dt², J·dt, J·dt², J·dt³, J·dt⁴, J·dt⁵, W·dt, W·dt², W·dt³]: one small product
    instead of building F and Q element by element (numpy call overhead dominates the
    estimator's 50 µs budget). F is the constant-acceleration transition (k constant); Q the
    discrete noise of white jerk (psd J) and white acceleration (psd W), per axis
    Q = J[dt⁵/20, dt⁴/8, dt³/6; ·, dt³/3, dt²/2; ·, ·, dt] + W[dt³/3, dt²/2, 0; ·, dt, 0; ·, ·, 0]."""
    def embed(m9: np.ndarray) -> np.ndarray:
        m = np.zeros((_N, _N))
        m[:9, :9] = m9
        return m.ravel()

    n2 = _N * _N
    stack = np.zeros((11, 2 * n2))
    stack[0, :n2] = np.eye(_N).ravel()
    stack[1, :n2] = embed(np.kron(np.eye(3, k=1), _I3))
    stack[2, :n2] = embed(np.kron(np.eye(3, k=2), _I3))
    # (row of c, block entry (i, j) of the per-axis 3×3, coefficient)
    terms = [(3, (2, 2), 1.0), (4, (1, 2), 0.5), (5, (0, 2), 1 / 6), (5, (1, 1), 1 / 3),
             (6, (0, 1), 1 / 8), (7, (0, 0), 1 / 20),
             (8, (1, 1), 1.0), (9, (0, 1), 0.5), (10, (0, 0), 1 / 3)]
    for row, (i, j), coef in terms:
        block = np.zeros((3, 3))
        block[i, j] = block[j, i] = coef
        stack[row, n2:] += embed(np.kron(block, _I3))
    return stack


_STACK = _transition_stack()


def transition(dt: float, jerk_psd: float, vel_psd: float) -> tuple[np.ndarray, np.ndarray]:
    """(F, Q) of the filter model over dt (s), each (10, 10): states [p, v, a, k]."""
    dt2 = dt * dt
    dt3 = dt2 * dt
    j, w = jerk_psd, vel_psd
    c = np.array([1.0, dt, 0.5 * dt2, j * dt, j * dt2, j * dt3, j * dt2 * dt2, j * dt2 * dt3,
                  w * dt, w * dt2, w * dt3])
    fq = c @ _STACK
    n2 = _N * _N
    return fq[:n2].reshape(_N, _N), fq[n2:].reshape(_N, _N)


class Estimator:
    """Relative navigation filter. Call `step` once per 1 s tick."""

    def __init__(self, config: EstimatorConfig):
        self.config = config
        self.x, self.P = self._augment(np.concatenate([config.initial_position, config.initial_velocity,
                                                       config.initial_acceleration]),
                                       config.initial_covariance)
        self.t_ns: int | None = None        # filter time; None until the first step
        self._pending: list[tuple[int, np.ndarray, np.ndarray]] = []  # (t_b ns, Δv, cov), sorted
        self._windows: list[tuple[int, int]] = []                     # no-measurement intervals, ns
        self._last_burn_stamp: int | None = None
        self._last_tag = {SHEAR_TOPIC: None, RANGE_TOPIC: None}
        self._consecutive_gate = {SHEAR_TOPIC: 0, RANGE_TOPIC: 0}
        self.rejected = {SHEAR_TOPIC: 0, RANGE_TOPIC: 0, COMMAND_TOPIC: 0}
        self.skipped_during_burn = 0
        self.updates = {SHEAR_TOPIC: 0, RANGE_TOPIC: 0}
        self._max_age_ns = int(config.max_age_s * NS_PER_S)
        self._late_ns = int(config.late_tolerance_s * NS_PER_S)

    # ------------------------------------------------------------------------- public API

    def step(self, t_ns: int, shear: ShearMeasurement | None, range_: RangeMeasurement | None,
             burn: DeltaVCommand | None) -> tuple[StateEstimate, list[Diagnostic]]:
        """Advance with this tick's inputs and return the estimate at t_ns (frame F).

        shear, range_: this tick's samples (None = no sample), processed at their time tags.
        burn: the controller's command of the previous tick (None or zero Δv = no burn); it acts
        at burn.stamp_ns + command_delay_s."""
        diags: list[Diagnostic] = []
        if self.t_ns is None:
            self._start(t_ns, [m.stamp_ns for m in (shear, range_) if m is not None])
        if burn is not None and burn.is_burn:
            self._register_burn(t_ns, burn, diags)
        if shear is not None and range_ is not None:
            meas = (shear, range_) if shear.stamp_ns <= range_.stamp_ns else (range_, shear)
        else:
            meas = (shear,) if shear is not None else (range_,) if range_ is not None else ()
        saved = (self.x, self.P, self.t_ns, self._pending[:])
        updated = False
        for m in meas:
            updated |= self._process(t_ns, m, diags)
        if updated:
            # Once per tick rather than per update: the update keeps P symmetric to rounding.
            self.P = 0.5 * (self.P + self.P.T)
        x, P = self._output(t_ns)
        if not math.isfinite(float(x.sum()) + float(P.sum())):
            # Cannot happen with validated inputs; if it ever did, this tick's updates are undone
            # (the state arrays are never modified in place, so the saved references are intact).
            self.x, self.P, self.t_ns, self._pending = saved
            diags.append(Diagnostic(t_ns, Level.ERROR, NAME, 'non-finite estimate: tick discarded', {}))
            x, P = self._output(t_ns)
        if self._windows:
            self._windows = [w for w in self._windows if w[1] >= t_ns - self._max_age_ns]
        return StateEstimate(t_ns, x[0:3].copy(), x[3:6].copy(), x[6:9].copy(), P[:9, :9].copy()), diags

    @property
    def dv_scale(self) -> tuple[float, float]:
        """Estimated ratio realised / commanded Δv (mainly the on-board mass error) and its 1σ."""
        return float(self.x[_K]), math.sqrt(float(self.P[_K, _K]))

    def _augment(self, x9: np.ndarray, P9: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """[p, v, a] and their covariance with the Δv scale k appended at its prior: 1 ± the
        on-board mass-knowledge error (fraction)."""
        P = np.zeros((_N, _N))
        P[:9, :9] = P9
        P[_K, _K] = self.config.mass_fraction_sigma ** 2
        return np.append(np.asarray(x9, dtype=float), 1.0), P

    def _output(self, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """Prediction of the filter state to the tick time, with the burns due by then."""
        horizon = [b for b in self._pending if b[0] < t_ns] if self._pending else []
        return self._predict(self.x, self.P, self.t_ns, t_ns, horizon)

    def _start(self, t_ns: int, tags: list[int]) -> None:
        """First step: the initial estimate describes the first tick. Samples delivered with it
        describe earlier instants, so the initial state is moved back to the earliest plausible
        tag (exact inverse transition, no process noise) instead of rejecting them as late."""
        oldest = t_ns - self._max_age_ns
        earlier = [int(t) for t in tags if oldest <= t < t_ns]
        self.t_ns = t_ns
        if earlier:
            t0 = min(earlier)
            F, _ = transition((t0 - t_ns) / NS_PER_S, 0.0, 0.0)
            self.x, self.P = F @ self.x, F @ self.P @ F.T
            self.t_ns = t0

    def restore(self, estimate: StateEstimate) -> None:
        """Restart from a published estimate (after a node crash): its state and covariance at
        its stamp become the filter state; the Δv scale (not published) restarts at its prior.
        Pending burns, burn windows and per-sensor tag history are forgotten (the burn of the tick
        before the crash is given again by the caller if it has not acted yet)."""
        x = np.concatenate([estimate.position, estimate.velocity, estimate.acceleration]).astype(float)
        P = np.asarray(estimate.covariance, dtype=float).reshape(9, 9)
        if not (np.isfinite(x).all() and np.isfinite(P).all()):
            raise ValueError('cannot restore from a non-finite estimate')
        self.x, self.P = self._augment(x, 0.5 * (P + P.T))
        self.t_ns = int(estimate.stamp_ns)
        self._pending.clear()
        self._windows.clear()
        self._last_burn_stamp = None
        self._last_tag = {k: None for k in self._last_tag}
        self._consecutive_gate = {k: 0 for k in self._consecutive_gate}

    # ------------------------------------------------------------------------- internals

    def _reject(self, t_ns: int, topic: str, reason: str, diags: list[Diagnostic]) -> bool:
        """Count and report a rejected input; False (the filter state was not updated)."""
        self.rejected[topic] += 1
        diags.append(Diagnostic(t_ns, Level.WARN, NAME, f'rejected {topic}: {reason}',
                                {'topic': topic, 'reason': reason, 'rejected_total': str(self.rejected[topic])}))
        return False

    def _register_burn(self, t_ns: int, burn: DeltaVCommand, diags: list[Diagnostic]) -> None:
        cfg = self.config
        dv = np.asarray(burn.delta_v, dtype=float)
        if burn.stamp_ns == self._last_burn_stamp:
            return                       # the same command given twice: apply it once
        if not np.isfinite(dv).all():
            self._reject(t_ns, COMMAND_TOPIC, 'non-finite', diags)
            return
        mag = float(np.linalg.norm(dv))
        if mag > cfg.max_delta_v_mps:
            self._reject(t_ns, COMMAND_TOPIC, f'implausible |dv| {mag:.3g} m/s', diags)
            return
        self._last_burn_stamp = burn.stamp_ns
        t_b = burn.stamp_ns + int(round(cfg.command_delay_s * NS_PER_S))
        u = dv / mag
        uu = np.outer(u, u)
        # The mass part of the magnitude error is the estimated scale k, not burn noise.
        along = cfg.magnitude_sigma ** 2 * mag * mag
        across = (cfg.angle_sigma_rad * mag) ** 2
        qb = along * uu + across * (_I3 - uu) + cfg.velocity_floor_sigma ** 2 * _I3
        self._pending.append((t_b, dv.copy(), qb))
        self._pending.sort(key=lambda b: b[0])
        margin = int(round(cfg.burn_margin_s * NS_PER_S))
        self._windows.append((t_b - margin, t_b + int(round(cfg.burn_window_s * NS_PER_S)) + margin))

    def _predict(self, x: np.ndarray, P: np.ndarray, t0_ns: int, t1_ns: int,
                 burns: list[tuple[int, np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
        """Propagate (x, P) from t0 to t1 (t1 ≥ t0) applying the burns in the list (sorted, t_b <
        t1). A burn with t_b ≤ t0 (known only after the filter passed it) is applied at t0 with
        the position shift it would have caused since t_b."""
        t = t0_ns
        for t_b, dv, qb in burns:
            if t_b > t:
                x, P = self._propagate(x, P, (t_b - t) / NS_PER_S)
                t = t_b
            # Realised Δv = k·dv: linear in the state, Jacobian G = ∂[p, v]/∂k.
            g = np.zeros(_N)
            g[0:3] = dv * ((t - t_b) / NS_PER_S)
            g[3:6] = dv
            x = x + g * float(x[_K])
            Pk = P[:, _K]
            P = P + np.outer(g, Pk) + np.outer(Pk, g) + float(P[_K, _K]) * np.outer(g, g)
            P[3:6, 3:6] += qb
        if t1_ns > t:
            x, P = self._propagate(x, P, (t1_ns - t) / NS_PER_S)
        return x, P

    def _propagate(self, x: np.ndarray, P: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        F, Q = transition(dt, self.config.jerk_psd, self.config.velocity_psd)
        return F @ x, F @ P @ F.T + Q

    def _advance_filter(self, t_tag: int) -> None:
        """Move the filter state to t_tag (≥ filter time), committing the burns on the way."""
        due = [b for b in self._pending if b[0] < t_tag] if self._pending else []
        if not due and t_tag <= self.t_ns:
            return
        if due:
            self._pending = [b for b in self._pending if b[0] >= t_tag]
        self.x, self.P = self._predict(self.x, self.P, self.t_ns, max(t_tag, self.t_ns), due)
        self.t_ns = max(t_tag, self.t_ns)

    def _process(self, t_ns: int, m, diags: list[Diagnostic]) -> bool:
        """Validate, gate and use one sample; True if the filter state was updated."""
        cfg = self.config
        is_shear = isinstance(m, ShearMeasurement)
        topic = SHEAR_TOPIC if is_shear else RANGE_TOPIC
        tag = int(m.stamp_ns)
        # Plain floats: this runs twice per tick and numpy scalar overhead dominates at this size.
        if is_shear:
            z = [float(m.shear[0]), float(m.shear[1])]
            c = m.covariance
            r00, r01, r11 = float(c[0][0]), 0.5 * (float(c[0][1]) + float(c[1][0])), float(c[1][1])
            values = (*z, r00, r01, r11)
        else:
            z = [float(m.range_m)]
            r00 = float(m.variance)
            values = (z[0], r00)
        # --- plausibility of the sample itself
        if not all(map(math.isfinite, values)):
            return self._reject(t_ns, topic, 'non-finite', diags)
        if not (r00 > 0.0 and (not is_shear or (r11 > 0.0 and r00 * r11 - r01 * r01 > 0.0))):
            return self._reject(t_ns, topic, 'covariance not positive definite', diags)
        if is_shear:
            if max(r00, r11) > cfg.max_sigma_shear_m ** 2:
                return self._reject(t_ns, topic, 'covariance implausibly large', diags)
            if max(abs(z[0]), abs(z[1])) > cfg.max_shear_m:
                return self._reject(t_ns, topic, 'absurd value', diags)
        else:
            if r00 > cfg.max_sigma_range_m ** 2:
                return self._reject(t_ns, topic, 'covariance implausibly large', diags)
            if not cfg.min_range_m <= z[0] <= cfg.max_range_m:
                return self._reject(t_ns, topic, 'absurd value', diags)
        # --- time tag
        if tag > t_ns:
            return self._reject(t_ns, topic, 'time tag in the future', diags)
        if tag < t_ns - self._max_age_ns:
            return self._reject(t_ns, topic, 'stale time tag', diags)
        last = self._last_tag[topic]
        if last is not None and tag <= last:
            return self._reject(t_ns, topic, 'duplicate time tag' if tag == last else 'out-of-order time tag',
                                diags)
        if tag < self.t_ns - self._late_ns:
            return self._reject(t_ns, topic, 'older than filter time', diags)
        self._last_tag[topic] = tag
        if self._windows and any(w0 <= tag <= w1 for w0, w1 in self._windows):
            self.skipped_during_burn += 1
            return False
        # --- χ² gate at the tag
        self._advance_filter(tag)
        P0 = self.P
        if is_shear:
            s00, s01, s11 = float(P0[0, 0]) + r00, float(P0[0, 1]) + r01, float(P0[1, 1]) + r11
            e0, e1 = z[0] - float(self.x[0]), z[1] - float(self.x[1])
            det = s00 * s11 - s01 * s01
            nis = (s11 * e0 * e0 - 2.0 * s01 * e0 * e1 + s00 * e1 * e1) / det
        else:
            s_r = float(P0[2, 2]) + r00
            e0 = z[0] - float(self.x[2])
            nis = e0 * e0 / s_r
        if not nis <= (cfg.nis_shear if is_shear else cfg.nis_range):
            self._consecutive_gate[topic] += 1
            if self._consecutive_gate[topic] < cfg.reopen_after:
                return self._reject(t_ns, topic, f'innovation gate (NIS {nis:.3g})', diags)
            self._reset_axes((0, 1) if is_shear else (2,), z)
            diags.append(Diagnostic(t_ns, Level.WARN, NAME, f'{topic}: gate reopened, axes reset', {
                'topic': topic, 'consecutive_rejections': str(self._consecutive_gate[topic])}))
            P0 = self.P
            if is_shear:
                s00, s01, s11 = float(P0[0, 0]) + r00, float(P0[0, 1]) + r01, float(P0[1, 1]) + r11
                e0, e1 = z[0] - float(self.x[0]), z[1] - float(self.x[1])
                det = s00 * s11 - s01 * s01
            else:
                s_r = float(P0[2, 2]) + r00
                e0 = z[0] - float(self.x[2])
        self._consecutive_gate[topic] = 0
        # --- Kalman update in covariance form P − K H P (symmetrised once per tick in step);
        # explicit 2×2 inverse (numpy's generic inverse costs more than the whole update here).
        if is_shear:
            PHt = P0[:, 0:2]
            K = PHt @ np.array([[s11 / det, -s01 / det], [-s01 / det, s00 / det]])
            x = self.x + K @ np.array([e0, e1])
            P = P0 - K @ PHt.T
        else:
            ph = P0[:, 2]
            k = ph / s_r
            x = self.x + k * e0
            P = P0 - k[:, None] * ph[None, :]
        self.x, self.P = x, P
        self.updates[topic] += 1
        return True

    def _reset_axes(self, axes: tuple[int, ...], z: list[float]) -> None:
        """Reset the uncertainty of the measured `axes` (cross-terms with them cleared): velocity
        and acceleration to the initial covariance, position to at least the squared innovation
        of the sample `z` that is about to be used, so that the filter snaps to it."""
        init = self.config.initial_covariance
        states = [k + 3 * j for j in range(3) for k in axes]
        self.P = self.P.copy()          # never in place: step() may need the previous P back
        self.P[states, :] = 0.0
        self.P[:, states] = 0.0
        for s in states:
            self.P[s, s] = init[s, s]
        for k, zk in zip(axes, z):
            self.P[k, k] = max(init[k, k], (zk - float(self.x[k])) ** 2)
