"""Kalman filter on the starshade's relative position, velocity and non-thrust acceleration in
frame F, with a constant-acceleration model (docs/design.md section 6): the seeds' 9 states [p, v, a].
With `estimate_delta_v_scale` (an addition beyond the seeds, off by default) it carries one more,
hidden state: the Δv scale k = realised / commanded Δv (state order [p, v, a, k]); the published
estimate is always the 9-state [p, v, a] with its 9×9 covariance.

Time handling. Measurements describe the state some time before they are delivered, and carry the
sensor's time tag; they are processed at their tags. The sensors tag a sample at the end of their
systematic delay (1 s, unknown to the flight software), so by default the filter believes each
sample 1 s younger than it is; with `sensor_delay_compensation.enabled` (an addition) it subtracts
a calibrated `sensor_delay_compensation.delay_s` from every tag first. The filter state lives at
the time of the last processed measurement (the "filter time"), and each `step` returns a
prediction of it to the tick time. A measurement tagged
- up to `future_tolerance_s` after the tick time (the per-run tag bias can put a tag a little
  ahead of the flight software's clock) is processed at the tick time; later ones are rejected
  ("time tag in the future"),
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
the nominal command delay (thrust start t_b). It is applied to the velocity as an impulse just
after t_b: the estimate at t_b itself (the tick after the command) is still the pre-burn state,
like the truth at that instant, and includes the burn from the next tick on (the controller's
minimum burn interval, > the command delay, keeps it from commanding again meanwhile). The
execution errors enter as an added velocity covariance (the seeds' "different Q matrix"): along
the Δv, σ_along²|Δv|²; across, (σ_angle² + σ_hold²)|Δv|², σ_hold covering the turn of the body
between the command and the burn that the seeds' allocator ignores; plus a floor. In the seeds' 9-state filter σ_along
combines the per-burn magnitude error and the on-board mass-knowledge error (50 kg 3σ, the seeds'
driving error source). With the Δv-scale state the mass error, a per-run bias the same for every
burn, is not burn noise but the prior of k (1 ± σ_mass); the burn is applied as k·Δv and the
filter learns k from the velocity change each burn really caused. Measurements tagged within
[t_b − margin, t_b + window + margin] are not used (the burn is < 1 s; the margin covers the
unknown delay variation and time-tag errors); they are counted in `skipped_during_burn`, not
reported as faults.

Gating. Non-finite values or covariances, covariances that are not positive definite or absurdly
large, shear components or ranges outside plausible bounds, and innovations whose normalised
squared innovation exceeds the χ² gate are rejected, counted per topic and reported as WARN
diagnostics. A sensor rejected by the χ² gate `reopen_after` times in a row means the filter,
not the sensor, has diverged: the filter resets that sensor's axes to the initial uncertainty and
accepts the sample. The output is checked finite every tick; a non-finite result (impossible with
validated inputs) undoes that tick's updates and is reported. The normalised innovation squared
of each sample used in the last step is in `last_nis` (for consistency checks).
"""
from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import NamedTuple

import numpy as np

from starshade_msgs_py.diagnostics import DiagMessage, rejection
from starshade_msgs_py.interfaces import EstimatorStep
from starshade_msgs_py.topics import NODE_ESTIMATOR
from starshade_msgs_py.types import (
    NS_PER_S,
    DeltaVCommand,
    Diagnostic,
    Level,
    RangeMeasurement,
    ShearMeasurement,
    StateEstimate,
)

from .config import EstimatorConfig

NAME = NODE_ESTIMATOR
SHEAR_TOPIC = '/sensors/shear'
RANGE_TOPIC = '/sensors/range'
COMMAND_TOPIC = '/gnc/delta_v_cmd'

_I3 = np.eye(3)
_HALF_MAX = 0.5 * float(np.finfo(float).max)     # x + x overflows from here on
_N9 = 9          # the seeds' states: p, v, a (F)
_K = 9           # index of the Δv scale k when it is estimated (10 states)
_SHEAR_AXES = slice(0, 2)
_RANGE_AXES = slice(2, 3)


# Entries of F and Q as indices into the value vector `transition` builds,
# [0, 1, dt, ½dt², Q22, Q12, Q02, Q11, Q01, Q00] (Qij the per-axis entry between the
# derivatives i and j: 0 position, 1 velocity, 2 acceleration), per state count n.
_VALUE_ONE, _VALUE_DT, _VALUE_HALF_DT2 = 1, 2, 3
_VALUE_Q = {(2, 2): 4, (1, 2): 5, (0, 2): 6, (1, 1): 7, (0, 1): 8, (0, 0): 9}


def _transition_index(n: int) -> np.ndarray:
    """(2, n, n) indices such that `values[index]` is [F(dt), Q(dt)] for the value vector of
    `transition`: F the constant-acceleration transition (k, if present, held constant), Q the
    per-axis block of the discrete process noise on each of the three axes."""
    index = np.zeros((2, n, n), dtype=np.intp)
    index[0][np.arange(n), np.arange(n)] = _VALUE_ONE
    for axis in range(3):
        for i in range(3):
            for j in range(i, 3):
                row, col = 3 * i + axis, 3 * j + axis
                if j == i + 1:
                    index[0, row, col] = _VALUE_DT
                elif j == i + 2:
                    index[0, row, col] = _VALUE_HALF_DT2
                index[1, row, col] = index[1, col, row] = _VALUE_Q[(i, j)]
    return index


_TRANSITION_INDEX = {n: _transition_index(n) for n in (_N9, _N9 + 1)}


def transition(dt: float, jerk_psd: float, vel_psd: float, n: int = _N9) -> tuple[np.ndarray, np.ndarray]:
    """Transition and process noise of the filter model over dt.

    Q is the discrete noise of white jerk (psd J) and white acceleration (psd W), per axis
    Q = J[dt⁵/20, dt⁴/8, dt³/6; ·, dt³/3, dt²/2; ·, ·, dt] + W[dt³/3, dt²/2, 0; ·, dt, 0; ·, ·, 0].
    The ten distinct values are computed as plain floats and spread over F and Q by one index
    lookup: numpy's call overhead, not arithmetic, is the cost at this size.

    Parameters
    ----------
    dt : float
        Time step (s); negative steps give the exact inverse transition (use zero noise then).
    jerk_psd, vel_psd : float
        White jerk (m²/s⁵) and white acceleration (m²/s³) power spectral densities per axis.
    n : int
        9 (states [p, v, a]) or 10 (with the Δv scale k, held constant).

    Returns
    -------
    F, Q : numpy.ndarray
        Each (n, n).
    """
    dt2 = dt * dt
    dt3 = dt2 * dt
    j, w = jerk_psd, vel_psd
    jdt3 = j * dt3
    values = np.array([0.0, 1.0, dt, 0.5 * dt2,
                       j * dt, j * dt2 * 0.5, jdt3 * (1 / 6),
                       jdt3 * (1 / 3) + w * dt, j * dt2 * dt2 * (1 / 8) + w * dt2 * 0.5,
                       j * dt2 * dt3 * (1 / 20) + w * dt3 * (1 / 3)])
    F, Q = values[_TRANSITION_INDEX[n]]
    return F, Q


# `Estimator.screen`'s reason for a sample tagged after the tick (a node shell asks for it).
TAG_IN_THE_FUTURE = 'time tag in the future'

class _Sample(NamedTuple):
    """One shear or range sample in the filter's terms: measured axes of the position, values,
    covariance, and the tag at which it is processed (after any delay compensation)."""
    topic: str
    axes: slice
    z: np.ndarray           # (d,) m
    R: np.ndarray           # (d, d) m²
    tag_ns: int
    z_values: list[float]   # z and R (row-major) as plain floats, for the checks
    R_values: list[float]


class Estimator:
    """Relative navigation filter. Call `step` once per 1 s tick.

    Parameters
    ----------
    config : EstimatorConfig
        Initial estimate, noise model, gates and the additions' switches.
    """

    def __init__(self, config: EstimatorConfig):
        self.config = config
        self.n_states = _N9 + 1 if config.estimate_delta_v_scale else _N9
        self.x, self.P = self._augment(np.concatenate([config.initial_position, config.initial_velocity,
                                                       config.initial_acceleration]),
                                       config.initial_covariance)
        self.t_ns: int | None = None        # filter time; None until the first step
        self._pending: list[tuple[int, np.ndarray, np.ndarray]] = []  # (t_b ns, Δv, cov), sorted
        self._windows: list[tuple[int, int]] = []                     # no-measurement intervals, ns
        self._last_burn_stamp: int | None = None
        self._last_tag: dict[str, int | None] = {SHEAR_TOPIC: None, RANGE_TOPIC: None}
        self._consecutive_gate = {SHEAR_TOPIC: 0, RANGE_TOPIC: 0}
        self.rejected = {SHEAR_TOPIC: 0, RANGE_TOPIC: 0, COMMAND_TOPIC: 0}
        self.skipped_during_burn = 0
        self.updates = {SHEAR_TOPIC: 0, RANGE_TOPIC: 0}
        self.last_nis: dict[str, float] = {}   # topic -> NIS of its sample used in the last step
        self._max_age_ns = int(config.max_age_s * NS_PER_S)
        self._late_ns = int(config.late_tolerance_s * NS_PER_S)
        self._future_ns = int(config.future_tolerance_s * NS_PER_S)
        self._tag_shift_ns = (int(round(config.sensor_delay_s * NS_PER_S))
                              if config.compensate_sensor_delay else 0)
        self._state_period_ns = int(round(config.state_period_s * NS_PER_S))

    # ------------------------------------------------------------------------- public API

    def step(self, t_ns: int, shear: ShearMeasurement | None, range_: RangeMeasurement | None,
             burn: DeltaVCommand | None) -> EstimatorStep:
        """Advance with this tick's inputs and return the estimate at the tick.

        Parameters
        ----------
        t_ns : int
            Tick time (sim time, ns).
        shear, range_ : ShearMeasurement or RangeMeasurement or None
            This tick's samples (None = no sample), processed at their time tags.
        burn : DeltaVCommand or None
            The controller's command of the previous tick (None or zero Δv = no burn); it acts at
            burn.stamp_ns + command_delay_s.

        Returns
        -------
        estimate : StateEstimate
            [p, v, a] at t_ns in frame F with its 9×9 covariance.
        diagnostics : list of Diagnostic
            Rejected inputs, gate resets, a discarded tick.
        """
        diags: list[Diagnostic] = []
        self.last_nis = {}
        if self.t_ns is None:
            self._start(t_ns, [m.stamp_ns - self._tag_shift_ns for m in (shear, range_) if m is not None])
        if burn is not None and burn.is_burn:
            self._register_burn(t_ns, burn, diags)
        # in tag order, the shear first on equal tags (a stable sort of [shear, range])
        if shear is None or range_ is None:
            samples: list[ShearMeasurement | RangeMeasurement] = [m for m in (shear, range_) if m is not None]
        elif range_.stamp_ns < shear.stamp_ns:
            samples = [range_, shear]
        else:
            samples = [shear, range_]
        saved = (self.x, self.P, self.t_ns, self._pending[:])
        updated = False
        for m in samples:
            updated |= self._process(t_ns, m, diags)
        if updated:
            # Once per tick rather than per update: the update keeps P symmetric to rounding.
            self.P = 0.5 * (self.P + self.P.T)
        x, P = self._output(t_ns)
        # np.add.reduce is what ndarray.sum calls, without its Python wrapper
        if not math.isfinite(float(np.add.reduce(x)) + float(np.add.reduce(P, axis=None))):
            # Cannot happen with validated inputs; if it ever did, this tick's updates are undone
            # (the state arrays are never modified in place, so the saved references are intact).
            self.x, self.P, self.t_ns, self._pending = saved
            diags.append(Diagnostic(t_ns, Level.ERROR, NAME, 'non-finite estimate: tick discarded', {}))
            x, P = self._output(t_ns)
        if self._windows:
            self._windows = [w for w in self._windows if w[1] >= t_ns - self._max_age_ns]
        if self._state_period_ns and t_ns % self._state_period_ns == 0:
            diags.append(state_diagnostic(t_ns, x, P))
        # one copy of the state, shared by the three vectors: the filter's own arrays stay private
        out = x[:9].copy()
        return EstimatorStep(StateEstimate(t_ns, out[0:3], out[3:6], out[6:9], P[:9, :9].copy()), diags)

    @property
    def dv_scale(self) -> tuple[float, float]:
        """Estimated ratio realised / commanded Δv (mainly the on-board mass error) and its 1σ;
        (1, 0) when the scale is not estimated (the seeds' filter assumes the commanded Δv)."""
        if self.n_states == _N9:
            return 1.0, 0.0
        return float(self.x[_K]), math.sqrt(float(self.P[_K, _K]))

    def restore(self, estimate: StateEstimate, state: Mapping[str, str] | None = None) -> None:
        """Restart from a published estimate (after a node crash).

        Its state and covariance at its stamp become the filter state. `state`, the values of
        this filter's last `state` event (`state_diagnostic`, at its stamp t_c ≤ the estimate's),
        adds what the estimate does not publish: the Δv scale, if estimated, and the covariance
        between the blocks. At the estimate's own stamp it is the filter state exactly; older, its
        Δv scale and variance are taken as they were at t_c (a per-run bias, learnt at the burns),
        and the cross-covariances are rebuilt from its correlations with the estimate's standard
        deviations, the blocks the estimate publishes kept as published; if that is not positive
        definite (the blocks' correlations moved since t_c), the whole covariance is the state's
        correlations scaled to the estimate's standard deviations. Without it the Δv scale
        restarts at its prior and the covariance is the published blocks. Pending burns, burn windows and
        per-sensor tag history are forgotten (the burn of the tick before the crash is given again
        by the caller if it has not acted yet).

        Parameters
        ----------
        estimate : StateEstimate
            A published estimate; its 9×9 covariance may hold only the diagonal blocks.
        state : mapping of str to str, optional
            The values of the filter's last `state` event.

        Raises
        ------
        ValueError
            If the estimate or the state is not finite, or the state is not of this filter.
        """
        x = np.concatenate([estimate.position, estimate.velocity, estimate.acceleration]).astype(float)
        P = np.asarray(estimate.covariance, dtype=float).reshape(9, 9)
        if not (np.isfinite(x).all() and np.isfinite(P).all()):
            raise ValueError('cannot restore from a non-finite estimate')
        self.x, self.P = self._augment(x, 0.5 * (P + P.T))
        if state is not None:
            self._restore_state(int(estimate.stamp_ns), state)
        self.t_ns = int(estimate.stamp_ns)
        self._pending.clear()
        self._windows.clear()
        self._last_burn_stamp = None
        self._last_tag = {k: None for k in self._last_tag}
        self._consecutive_gate = {k: 0 for k in self._consecutive_gate}

    def _restore_state(self, stamp_ns: int, state: Mapping[str, str]) -> None:
        """Fold the last `state` event into the state and covariance `restore` just set."""
        t_c = int(state['stamp_ns'])
        x_c = np.array(json.loads(state['x']), dtype=float)
        P_c = np.array(json.loads(state['covariance']), dtype=float)
        n = self.n_states
        if x_c.shape != (n,) or P_c.shape != (n * n,) or t_c > stamp_ns:
            raise ValueError(f'a state of {x_c.size} values at {t_c} ns does not fit a {n}-state filter at {stamp_ns} ns')
        P_c = P_c.reshape(n, n)
        if not (np.isfinite(x_c).all() and np.isfinite(P_c).all()):
            raise ValueError('cannot restore from a non-finite state')
        if t_c == stamp_ns:
            self.x, self.P = x_c, 0.5 * (P_c + P_c.T)
            return
        x, P = self.x.copy(), self.P.copy()
        x[_N9:] = x_c[_N9:]
        P[_N9:, _N9:] = P_c[_N9:, _N9:]
        sd_c = np.sqrt(np.diag(P_c))
        sd = np.sqrt(np.diag(P))
        full = np.outer(sd, sd) * P_c / np.outer(sd_c, sd_c)
        blocks = np.zeros((n, n), dtype=bool)
        for lo, hi in ((0, 3), (3, 6), (6, 9), (9, n)):
            blocks[lo:hi, lo:hi] = True
        scaled = 0.5 * (full + full.T)           # D C_c D: positive definite as the state's P is
        full[blocks] = P[blocks]
        full = 0.5 * (full + full.T)
        try:
            np.linalg.cholesky(full)
        except np.linalg.LinAlgError:
            full = scaled       # the published blocks' own correlations do not fit the older ones
        self.x, self.P = x, full

    # ------------------------------------------------------------------------- state and time

    def _augment(self, x9: np.ndarray, P9: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """[p, v, a] and their covariance, with the Δv scale k appended at its prior (1 ± the
        on-board mass-knowledge error, fraction) when it is estimated."""
        x9 = np.asarray(x9, dtype=float)
        if self.n_states == _N9:
            return x9.copy(), np.array(P9, dtype=float)
        P = np.zeros((self.n_states, self.n_states))
        P[:9, :9] = P9
        P[_K, _K] = self.config.mass_fraction_sigma ** 2
        return np.append(x9, 1.0), P

    @property
    def _started_t_ns(self) -> int:
        """The filter time, once the first step has set it."""
        assert self.t_ns is not None, 'the filter has not started'
        return self.t_ns

    def _output(self, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """Prediction of the filter state to the tick time, with the burns due by then."""
        horizon = [b for b in self._pending if b[0] < t_ns] if self._pending else []
        return self._predict(self.x, self.P, self._started_t_ns, t_ns, horizon)

    def _start(self, t_ns: int, tags: list[int]) -> None:
        """First step: the initial estimate describes the first tick. Samples delivered with it
        describe earlier instants, so the initial state is moved back to the earliest plausible
        tag (exact inverse transition, no process noise) instead of rejecting them as late."""
        oldest = t_ns - self._max_age_ns
        earlier = [int(t) for t in tags if oldest <= t < t_ns]
        self.t_ns = t_ns
        if earlier:
            t0 = min(earlier)
            F, _ = transition((t0 - t_ns) / NS_PER_S, 0.0, 0.0, self.n_states)
            self.x, self.P = F @ self.x, F @ self.P @ F.T
            self.t_ns = t0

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
        # With the Δv-scale state the mass part of the magnitude error is k, not burn noise.
        mass_var = 0.0 if self.n_states > _N9 else cfg.mass_fraction_sigma ** 2
        along = (cfg.magnitude_sigma ** 2 + mass_var) * mag * mag
        across = (cfg.angle_sigma_rad ** 2 + cfg.attitude_hold_sigma_rad ** 2) * mag * mag
        qb = along * uu + across * (_I3 - uu) + cfg.velocity_floor_sigma ** 2 * _I3
        self._pending.append((t_b, dv.copy(), qb))
        self._pending.sort(key=lambda b: b[0])
        margin = int(round(cfg.burn_margin_s * NS_PER_S))
        self._windows.append((t_b - margin, t_b + int(round(cfg.burn_window_s * NS_PER_S)) + margin))

    def _predict(self, x: np.ndarray, P: np.ndarray, t0_ns: int, t1_ns: int,
                 burns: list[tuple[int, np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
        """Propagate (x, P) from t0 to t1 (t1 ≥ t0) applying the burns in the list (sorted, t_b <
        t1). A burn with t_b ≤ t0 (known only after the filter passed it) is applied at t0 with
        the position shift (and its uncertainty) it would have caused since t_b."""
        t = t0_ns
        for t_b, dv, qb in burns:
            if t_b > t:
                x, P = self._propagate(x, P, (t_b - t) / NS_PER_S)
                t = t_b
            since = (t - t_b) / NS_PER_S
            # Realised Δv = k·dv (k ≡ 1 in the 9-state filter): G = ∂[p, v]/∂(realised Δv scale).
            g = np.zeros(self.n_states)
            g[0:3] = dv * since
            g[3:6] = dv
            if self.n_states == _N9:
                x, P = x + g, P.copy()      # never in place: step() may need the previous P back
            else:
                x = x + g * float(x[_K])
                Pk = P[:, _K]
                P = P + np.outer(g, Pk) + np.outer(Pk, g) + float(P[_K, _K]) * np.outer(g, g)
            if since > 0.0:
                P[0:3, 0:3] += qb * since * since
                P[0:3, 3:6] += qb * since
                P[3:6, 0:3] += qb * since
            P[3:6, 3:6] += qb
        if t1_ns > t:
            x, P = self._propagate(x, P, (t1_ns - t) / NS_PER_S)
        return x, P

    def _propagate(self, x: np.ndarray, P: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        F, Q = transition(dt, self.config.jerk_psd, self.config.velocity_psd, self.n_states)
        return F @ x, F @ P @ F.T + Q

    def _advance_filter(self, t_tag: int) -> None:
        """Move the filter state to t_tag (≥ filter time), committing the burns on the way."""
        due = [b for b in self._pending if b[0] < t_tag] if self._pending else []
        t_filter = self._started_t_ns
        if not due and t_tag <= t_filter:
            return
        if due:
            self._pending = [b for b in self._pending if b[0] >= t_tag]
        self.x, self.P = self._predict(self.x, self.P, t_filter, max(t_tag, t_filter), due)
        self.t_ns = max(t_tag, t_filter)

    # ------------------------------------------------------------------------- one measurement

    def screen(self, t_ns: int, m: ShearMeasurement | RangeMeasurement) -> str | None:
        """Why the filter would reject sample `m` at tick `t_ns` now, or None if it would take it
        (to the χ² gate). Changes nothing: a node shell uses it to tell which queued message can
        stand for a sensor's sample of the tick."""
        sample = self._read(m)
        return self._implausible(sample) or self._bad_tag(t_ns, sample)

    def _process(self, t_ns: int, m: ShearMeasurement | RangeMeasurement, diags: list[Diagnostic]) -> bool:
        """Validate, gate and use one sample; True if the filter state was updated."""
        sample = self._read(m)
        reason = self._implausible(sample) or self._bad_tag(t_ns, sample)
        if reason is not None:
            return self._reject(t_ns, sample.topic, reason, diags)
        self._last_tag[sample.topic] = sample.tag_ns
        if self._windows and any(w0 <= sample.tag_ns <= w1 for w0, w1 in self._windows):
            self.skipped_during_burn += 1
            return False
        self._advance_filter(min(sample.tag_ns, t_ns))
        innovation = self._gated_innovation(t_ns, sample, diags)
        if innovation is None:
            return False
        self._update(sample, *innovation)
        return True

    def _read(self, m: ShearMeasurement | RangeMeasurement) -> _Sample:
        """The sample as measured axes, values and covariance (symmetrised), at its tag minus the
        compensated sensor delay."""
        tag = int(m.stamp_ns) - self._tag_shift_ns
        if isinstance(m, ShearMeasurement):
            z = np.asarray(m.shear, dtype=float)[:2]
            c = np.asarray(m.covariance, dtype=float)
            r = c.ravel().tolist()
            # A symmetric R is its own symmetrisation, ½(c + cᵀ) = c exactly, unless c + c
            # overflows: then the symmetrised (infinite) one is kept, as the checks must see it.
            if not (len(r) == 4 and r[1] == r[2] and max(map(abs, r)) < _HALF_MAX):
                c = 0.5 * (c + c.T)
                r = c.ravel().tolist()
            return _Sample(SHEAR_TOPIC, _SHEAR_AXES, z, c, tag, z.tolist(), r)
        z_m, var = float(m.range_m), float(m.variance)
        return _Sample(RANGE_TOPIC, _RANGE_AXES, np.array([z_m]), np.array([[var]]), tag, [z_m], [var])

    def _implausible(self, s: _Sample) -> str | None:
        """Why the sample itself cannot be used (None if it can). Checked on plain floats: numpy's
        per-call overhead on a 2-vector and a 2×2 costs more than the whole filter update."""
        cfg = self.config
        z, r = s.z_values, s.R_values
        if not (all(map(math.isfinite, z)) and all(map(math.isfinite, r))):
            return 'non-finite'
        r00 = r[0]
        # positive definite: 1×1 positive, or 2×2 with positive diagonal and determinant (R is
        # symmetric, so its closed-form determinant is exact to rounding)
        if not (r00 > 0.0 and (len(r) == 1 or (r[3] > 0.0 and r00 * r[3] - r[1] * r[2] > 0.0))):
            return 'covariance not positive definite'
        if s.topic == SHEAR_TOPIC:
            if max(r00, r[3]) > cfg.max_sigma_shear_m ** 2:
                return 'covariance implausibly large'
            if max(map(abs, z)) > cfg.max_shear_m:
                return 'absurd value'
        else:
            if r00 > cfg.max_sigma_range_m ** 2:
                return 'covariance implausibly large'
            if not cfg.min_range_m <= z[0] <= cfg.max_range_m:
                return 'absurd value'
        return None

    def _bad_tag(self, t_ns: int, s: _Sample) -> str | None:
        """Why the sample's time tag cannot be used (None if it can)."""
        tag = s.tag_ns
        if tag > t_ns + self._future_ns:
            return TAG_IN_THE_FUTURE
        if tag < t_ns - self._max_age_ns:
            return 'stale time tag'
        last = self._last_tag[s.topic]
        if last is not None and tag <= last:
            return 'duplicate time tag' if tag == last else 'out-of-order time tag'
        # Before the first step there is no filter time: that step moves back to the earliest tag.
        if self.t_ns is not None and tag < self.t_ns - self._late_ns:
            return 'older than filter time'
        return None

    def _innovation(self, s: _Sample) -> tuple[np.ndarray | float, np.ndarray | float, float]:
        """Innovation e, its inverse covariance S⁻¹ (explicit 1×1 / 2×2 inverse: numpy's generic
        one costs more than the whole update at this size) and the NIS eᵀS⁻¹e. For a 1-d
        sample (range) e and S⁻¹ are plain floats: every product of its update is then a single
        multiplication, the rounding of the 1-term matrix products they replace."""
        if len(s.z_values) == 1:
            k = s.axes.start
            e1 = s.z_values[0] - float(self.x[k])
            S1 = float(self.P[k, k]) + s.R_values[0]
            S1_inv = 1.0 / S1 if S1 != 0.0 else math.inf      # numpy's 1 / 0
            return e1, S1_inv, e1 * S1_inv * e1
        e = s.z - self.x[s.axes]
        S = self.P[s.axes, s.axes] + s.R
        if S.shape[0] == 1:
            S_inv = 1.0 / S
        else:
            (s00, s01), (s10, s11) = S.tolist()
            det = s00 * s11 - s01 * s10
            S_inv = np.array([[s11 / det, -s01 / det], [-s10 / det, s00 / det]])
        return e, S_inv, float(e @ S_inv @ e)

    def _gated_innovation(self, t_ns: int, s: _Sample,
                          diags: list[Diagnostic]) -> tuple[np.ndarray | float, np.ndarray | float, float] | None:
        """The sample's innovation if it passes the χ² gate, else None (rejected and reported).
        After `reopen_after` consecutive rejections of one sensor the filter resets that sensor's
        axes and lets the sample through, with the innovation against the reset covariance."""
        cfg = self.config
        innovation = self._innovation(s)
        nis = innovation[2]
        if nis <= (cfg.nis_shear if s.topic == SHEAR_TOPIC else cfg.nis_range):
            self._consecutive_gate[s.topic] = 0
            return innovation
        self._consecutive_gate[s.topic] += 1
        if self._consecutive_gate[s.topic] < cfg.reopen_after:
            self._reject(t_ns, s.topic, f'innovation gate (NIS {nis:.3g})', diags)
            return None
        self._reset_axes(s)
        diags.append(Diagnostic(t_ns, Level.WARN, NAME, f'{s.topic}: gate reopened, axes reset', {
            'topic': s.topic, 'consecutive_rejections': str(self._consecutive_gate[s.topic])}))
        self._consecutive_gate[s.topic] = 0
        return self._innovation(s)

    def _update(self, s: _Sample, e: np.ndarray | float, S_inv: np.ndarray | float, nis: float) -> None:
        """Kalman update in covariance form P − K H P (symmetrised once per tick in step), with
        the innovation e and its inverse covariance S⁻¹ from `_innovation`."""
        if isinstance(e, float):
            Pk = self.P[:, s.axes.start]
            K1 = Pk * S_inv
            self.x = self.x + K1 * e
            self.P = self.P - np.multiply.outer(K1, Pk)
        else:
            PHt = self.P[:, s.axes]
            K = PHt @ S_inv
            self.x = self.x + K @ e
            self.P = self.P - K @ PHt.T
        self.updates[s.topic] += 1
        self.last_nis[s.topic] = nis

    def _reset_axes(self, s: _Sample) -> None:
        """Reset the uncertainty of the measured axes (cross-terms with them cleared): velocity
        and acceleration to the initial covariance, position to at least the squared innovation
        of the sample that is about to be used, so that the filter snaps to it."""
        init = self.config.initial_covariance
        axes = range(s.axes.start, s.axes.stop)
        states = [k + 3 * j for j in range(3) for k in axes]
        self.P = self.P.copy()          # never in place: step() may need the previous P back
        self.P[states, :] = 0.0
        self.P[:, states] = 0.0
        for i in states:
            self.P[i, i] = init[i, i]
        for k, zk in zip(axes, s.z):
            self.P[k, k] = max(init[k, k], (float(zk) - float(self.x[k])) ** 2)

    def _reject(self, t_ns: int, topic: str, reason: str, diags: list[Diagnostic]) -> bool:
        """Count and report a rejected input; False (the filter state was not updated)."""
        self.rejected[topic] += 1
        diags.append(Diagnostic(t_ns, Level.WARN, NAME, rejection(topic, reason),
                                {'topic': topic, 'reason': reason, 'rejected_total': str(self.rejected[topic])}))
        return False


def state_diagnostic(t_ns: int, x: np.ndarray, P: np.ndarray) -> Diagnostic:
    """The filter's `state` event: every state and the whole covariance at tick `t_ns` (the
    estimate's prediction, the Δv scale included), JSON with full float precision, which
    `Estimator.restore` takes back as it was."""
    return Diagnostic(t_ns, Level.OK, NAME, DiagMessage.STATE, {
        'stamp_ns': str(int(t_ns)), 'x': json.dumps([float(v) for v in x]),
        'covariance': json.dumps([float(v) for v in np.asarray(P).ravel()])})
