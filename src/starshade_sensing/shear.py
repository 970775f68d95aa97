"""LOWFS shear sensor core: lateral offset (x, y) of the starshade in F, 1 Hz, with timing errors.

Two error models behind one interface (docs/design.md section 5):
- 'conservative' (default in formation runs, as in the seeds): Gaussian errors whose σ depends on
  the lateral offset through the image sensor's blue-band, 8th-magnitude 3σ-versus-offset curve
  (`data/conservative_curve.json`, made by `scripts/lowfs_performance.py`), scaled so that the
  best 3σ anywhere equals `conservative.best_sigma_3_m` (0.30 m).
- 'image': the LOWFS image-matching chain (`starshade_sensing.lowfs`).
"""
from __future__ import annotations

import json
import math
from bisect import bisect_right
from dataclasses import dataclass, field
from importlib import resources
from typing import Protocol

import numpy as np

from starshade_msgs_py.types import RelativeAcceleration, RelativeState, ShearMeasurement

from .config import ShearConfig
from .timing import SampleTimer, TruthHistory

CURVE_RESOURCE = 'conservative_curve.json'


@dataclass(frozen=True)
class ErrorCurve:
    """3σ lateral error versus radial offset |(x, y)|, m; held constant beyond the last point."""
    radius_m: np.ndarray
    sigma_3_m: np.ndarray
    _radius: list[float] = field(init=False, repr=False, compare=False)
    _sigma_3: list[float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # plain lists for the per-sample lookup (frozen: set once, here)
        object.__setattr__(self, '_radius', np.asarray(self.radius_m, float).tolist())
        object.__setattr__(self, '_sigma_3', np.asarray(self.sigma_3_m, float).tolist())

    def sigma_3_at(self, radius_m: float) -> float:
        """The 3σ shear error (m) at a lateral offset `radius_m` (m), interpolated in the table.

        The same arithmetic as `numpy.interp` (same bin, same slope and order of operations, so
        the same bits), in plain floats: numpy's call overhead on one point exceeds the lookup.
        """
        xp, fp = self._radius, self._sigma_3
        x = float(radius_m)
        if math.isnan(x):
            return x
        j = bisect_right(xp, x) - 1
        if j < 0:
            return fp[0]
        if j >= len(xp) - 1 or xp[j] == x:
            return fp[j]
        slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
        return slope * (x - xp[j]) + fp[j]


def load_conservative_curve(best_sigma_3_m: float) -> ErrorCurve:
    """The shipped image-sensor curve scaled so that its minimum is `best_sigma_3_m`. The file
    stores the unscaled (robust) 3σ per axis of the image sensor."""
    data = json.loads(resources.files('starshade_sensing.data').joinpath(CURVE_RESOURCE).read_text())
    radius = np.asarray(data['radius_m'], float)
    raw = np.asarray(data['sigma_3_m'], float)
    return ErrorCurve(radius, raw * (best_sigma_3_m / raw.min()))


class ShearErrorModel(Protocol):
    """What a shear error model does: the measured offset and its covariance, or None (no fix)."""

    def measure(self, true_xy: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray] | None:
        """Measure the lateral offset `true_xy` (m)."""


class ConservativeShearModel:
    """Gaussian lateral error with the position-dependent σ of the scaled curve."""

    def __init__(self, config: ShearConfig):
        self.curve = load_conservative_curve(config.best_sigma_3_m)
        self._report_at_truth = config.sigma_reported_at == 'truth'

    def measure(self, true_xy: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray] | None:
        """One noisy sample.

        Parameters
        ----------
        true_xy : numpy.ndarray
            True lateral offset (x, y) at the sample instant, m.
        rng : numpy.random.Generator
            Draws the error (two standard normals per sample).

        Returns
        -------
        (numpy.ndarray, numpy.ndarray)
            Measured (x, y), m, with an error of the curve's σ at the true offset; and the
            reported covariance σ_r²·I, m², σ_r being the curve at the measured offset: the sensor
            can only know where it measured the starshade. Near the centre, where the curve has
            its local maximum, that under-reports the error (by 12 % at 0 m). With
            `conservative.sigma_reported_at: truth` (a truth-model diagnostic) σ_r = σ.
        """
        x, y = np.asarray(true_xy, float).tolist()
        sigma = self.curve.sigma_3_at(float(np.hypot(x, y))) / 3.0
        ex, ey = rng.standard_normal(2).tolist()
        mx, my = x + sigma * ex, y + sigma * ey
        reported = sigma if self._report_at_truth else self.curve.sigma_3_at(float(np.hypot(mx, my))) / 3.0
        r2 = reported ** 2
        return np.array([mx, my]), np.array([[r2, 0.0], [0.0, r2]])


class ShearSensor:
    """`observe()` once per tick with the truth at that tick; returns the sample delivered at this
    tick (see `starshade_sensing.timing`) or None. `dropped_samples` counts samples superseded in
    the same tick by a newer one; `rejected_samples` those the image model refused (weak signal)."""

    def __init__(self, config: ShearConfig, rng: np.random.Generator):
        self.config = config
        # Separate child streams for the sample-time jitter and the measurement error, so that a
        # model drawing more numbers per sample (the image chain) leaves the timing draws unchanged.
        timing_rng, self._rng = rng.spawn(2)
        self._timer = SampleTimer(config.timing, timing_rng)
        t = config.timing
        self._history = TruthHistory(span_s=t.systematic_delay_s + 3 * (t.sample_period_s + 1.0))
        self.model: ShearErrorModel
        if config.sensor_model == 'conservative':
            self.model = ConservativeShearModel(config)
        else:
            from .lowfs.sensor import ImageShearModel  # noqa: PLC0415  (heavy: library build; only when chosen)
            self.model = ImageShearModel(config)
        self.rejected_samples = 0

    @property
    def dropped_samples(self) -> int:
        """Samples lost so far (the sensor clock skipped a tick)."""
        return self._timer.dropped_samples

    def observe(self, relative: RelativeState, accel: RelativeAcceleration) -> ShearMeasurement | None:
        """One measurement of the current truth (None when no sample this tick)."""
        t_k = self._history.add(relative, accel)
        sample = self._timer.poll(t_k)
        if sample is None:
            return None
        true_xy = self._history.position_at(sample.true_time_s)[:2]
        result = self.model.measure(true_xy, self._rng)
        if result is None:
            self.rejected_samples += 1
            return None
        shear, cov = result
        return ShearMeasurement(stamp_ns=sample.tag_ns, shear=shear, covariance=cov)
