"""Sample timing of the shear and range sensors, and the truth at the true sample instants.

Timing model (docs/design.md section 3, the seeds' parameter table; everything here is unknown to the
flight software). All times are sim time, seconds unless suffixed `_ns`.

- The sensor runs on its own clock. Its schedule is s_n = t_first + n·(P + δ), n = 0, 1, ...,
  with t_first = the first tick it sees + φ, φ = `sample_phase_s` (0.5 s), P = `sample_period_s`
  (nominal, 1 s) and δ = `dispersion.clock_period_error_s` (per run; the seeds' "average sample
  time uncertainty, 10 ms 3σ": the clock's mean period is off, so over a run the samples drift
  against the 1 s ticks). Why φ: with samples exactly on the ticks (φ = 0) and D = 1 s, the 3 ms
  jitter alone would put about half the samples just after a tick, delivered one tick late,
  colliding with the next: ~20 % dropped samples at δ = 0, an artefact of the lockstep, not of
  the sensor. With φ = 0.5 s a sample is delivered 1.5 s after it was taken (the mean age over
  a run with any δ ≠ 0, whose drift sweeps the phase through all values).
- True sample instant: t_n = s_n + ε_n, ε_n ~ N(0, σ_ε²) drawn per sample from the sensor's rng,
  σ_ε = `sample_time_noise_3sigma_s` / 3 (seeds: 3 ms 3σ).
- Time tag the flight software receives: τ_n = s_n + D + b = t_n + D + b − ε_n, D =
  `systematic_delay_s` (seeds: 1 s, "systematic delay, unknown" on board), b =
  `dispersion.time_tag_bias_s` (per run; seeds: 100 ms 3σ). The sensor stamps a sample when it
  hands it over, after its processing delay, so the flight software, which does not know D,
  believes every sample D younger than it is. The tag follows the sensor's schedule and cannot
  see the jitter; it is rounded to integer ns.
- Delivery: sample n is delivered at the first tick t_k ≥ t_n + D. So (D = 1 s) the sample
  delivered at tick k was taken 1 to 2 s before it (1.5 s on average) and is tagged between t_k − 1 s and t_k,
  plus b: with b > 0 a tag can be up to b after the tick that delivers it. At most one sample
  is delivered per tick, the newest deliverable one; older undelivered ones are dropped
  (counted). When the clock runs slow a tick gets no new sample.
- A sample whose tag would be before sim time 0 is never taken (the sensor cannot tag before the
  epoch; only possible for the first sample with a tag bias below −(φ + D)).

The measured state is the truth at t_n, not at a tick (see `TruthHistory`).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from starshade_msgs_py.types import NS_PER_S, RelativeAcceleration, RelativeState, s_to_ns

from .config import TimingConfig

# Float comparisons of instants built from integer-ns ticks: 1 ns is below any modelled effect.
_EPS_S = 1e-9

_Vec = list[float]     # x, y, z


@dataclass(slots=True)     # not frozen: a frozen dataclass is several times slower to build, twice a tick
class Sample:
    """One sensor sample: index, true instant t_n (s) and the time tag τ_n (integer ns)."""
    index: int
    true_time_s: float
    tag_ns: int


class SampleTimer:
    """The sensor's sample schedule; `poll(t_k)` returns the sample to deliver at tick t_k."""

    def __init__(self, config: TimingConfig, rng: np.random.Generator):
        """`rng` draws only the sample-time jitter (one normal per sample)."""
        self._cfg = config
        self._rng = rng
        self._t_first: float | None = None
        self._next_index = 0
        self._pending: Sample | None = None    # next sample, its jitter already drawn
        self.dropped_samples = 0               # deliverable samples superseded by a newer one

    @property
    def true_period_s(self) -> float:
        """The sensor clock's true sample period (s): nominal + the per-run error."""
        return self._cfg.sample_period_s + self._cfg.clock_period_error_s

    def _draw_next(self) -> Sample:
        n = self._next_index
        self._next_index += 1
        assert self._t_first is not None, 'poll() sets the first sample time before any draw'
        scheduled = self._t_first + n * self.true_period_s
        jitter = self._rng.normal(0.0, self._cfg.sample_time_noise_sigma_s)
        cfg = self._cfg
        return Sample(n, scheduled + jitter, s_to_ns(scheduled + cfg.systematic_delay_s + cfg.time_tag_bias_s))

    def poll(self, t_k_s: float) -> Sample | None:
        """The newest not-yet-delivered sample with t_n + D ≤ t_k, or None."""
        if self._t_first is None:
            self._t_first = t_k_s + self._cfg.sample_phase_s
        ready: list[Sample] = []
        while True:
            if self._pending is None:
                self._pending = self._draw_next()
            if self._pending.true_time_s + self._cfg.systematic_delay_s > t_k_s + _EPS_S:
                break
            if self._pending.tag_ns >= 0:
                ready.append(self._pending)
            self._pending = None
        if not ready:
            return None
        self.dropped_samples += len(ready) - 1
        return ready[-1]


class TruthHistory:
    """The last few truth ticks, to evaluate the relative position at a true sample instant.

    Between two ticks the position is the cubic Hermite interpolant of the bracketing ticks'
    positions and velocities (error O(h⁴·jerk) for the smooth natural motion, ~1e-12 m here). It is
    preferred over propagating the earlier tick with its velocity and acceleration because it
    honours both ends: a burn inside the interval (velocity jump) moves the interpolant toward the
    next tick's true position instead of being ignored until the next tick, so the sampled
    position stays continuous in time. Outside the stored ticks (the first sample may fall before
    the first tick; a zero delay may ask for a time after the last) the nearest tick is propagated
    with its velocity and non-thrust acceleration.
    """

    def __init__(self, span_s: float):
        self._span_s = span_s
        # (t, position, velocity, acceleration), the vectors as lists of 3 floats: the
        # interpolation below runs on scalars, cheaper than numpy's per-call overhead on 3-vectors
        self._ticks: deque[tuple[float, _Vec, _Vec, _Vec]] = deque()

    def add(self, relative: RelativeState, accel: RelativeAcceleration) -> float:
        """Store one tick; return its time in s. Ticks older than the span are forgotten."""
        t = relative.stamp_ns / NS_PER_S
        self._ticks.append((t, np.asarray(relative.position, float).tolist(), np.asarray(relative.velocity, float).tolist(),
                            np.asarray(accel.acceleration, float).tolist()))
        while self._ticks and self._ticks[0][0] < t - self._span_s:
            self._ticks.popleft()
        return t

    def position_at(self, t: float) -> np.ndarray:
        """Relative position in F at time t (s), m."""
        ticks = self._ticks
        first, last = ticks[0], ticks[-1]
        if t <= first[0]:
            return _propagate(first, t)
        if t >= last[0]:
            return _propagate(last, t)
        for i in range(len(ticks) - 1, 0, -1):
            t0, p0, v0, _ = ticks[i - 1]
            if t0 <= t:
                t1, p1, v1, _ = ticks[i]
                h = t1 - t0
                u = (t - t0) / h
                u2, u3 = u * u, u * u * u
                c0, c1 = 2 * u3 - 3 * u2 + 1, (u3 - 2 * u2 + u) * h
                c2, c3 = -2 * u3 + 3 * u2, (u3 - u2) * h
                return np.array([c0 * p0[0] + c1 * v0[0] + c2 * p1[0] + c3 * v1[0],
                                 c0 * p0[1] + c1 * v0[1] + c2 * p1[1] + c3 * v1[1],
                                 c0 * p0[2] + c1 * v0[2] + c2 * p1[2] + c3 * v1[2]])
        raise AssertionError('unreachable: t is inside the stored ticks')



def _propagate(tick: tuple[float, _Vec, _Vec, _Vec], t: float) -> np.ndarray:
    t0, p, v, a = tick
    dt = t - t0
    return np.array([p[0] + v[0] * dt + 0.5 * a[0] * dt * dt, p[1] + v[1] * dt + 0.5 * a[1] * dt * dt,
                     p[2] + v[2] * dt + 0.5 * a[2] * dt * dt])
