"""S-band range sensor core: telescope–starshade distance (F z), ±500 m 3σ, with the same timing
errors as the shear sensor (`starshade_sensing.timing`)."""
from __future__ import annotations

import numpy as np

from starshade_msgs_py.types import RangeMeasurement, RelativeAcceleration, RelativeState

from .config import RangeConfig
from .timing import SampleTimer, TruthHistory


class RangeSensor:
    """`observe()` once per tick with the truth at that tick; returns the sample delivered at this
    tick or None. Range = z in F at the true sample instant + N(0, σ²), σ = `sigma_3_m` / 3;
    the reported variance is σ² (the error model does not depend on the geometry)."""

    def __init__(self, config: RangeConfig, rng: np.random.Generator):
        self.config = config
        timing_rng, self._rng = rng.spawn(2)     # jitter and range error: independent child streams
        self._timer = SampleTimer(config.timing, timing_rng)
        t = config.timing
        self._history = TruthHistory(span_s=t.systematic_delay_s + 3 * (t.sample_period_s + 1.0))

    @property
    def dropped_samples(self) -> int:
        """Samples lost so far (the sensor's own dropouts)."""
        return self._timer.dropped_samples

    def observe(self, relative: RelativeState, accel: RelativeAcceleration) -> RangeMeasurement | None:
        """One measurement of the current truth (None when no sample this tick)."""
        t_k = self._history.add(relative, accel)
        sample = self._timer.poll(t_k)
        if sample is None:
            return None
        z = float(self._history.position_at(sample.true_time_s)[2])
        sigma = self.config.sigma_m
        return RangeMeasurement(stamp_ns=sample.tag_ns, range_m=z + float(self._rng.normal(0.0, sigma)),
                                variance=sigma * sigma)
