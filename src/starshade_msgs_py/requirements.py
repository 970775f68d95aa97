"""The formation-keeping requirements and the rules that judge a run against them.

The one home of the limits (seed 000, "Precise and Efficient Formation Keeping at Earth-Sun L2
for Starshade Missions": lateral within a 1 m radius of the line of sight, longitudinal within
±250 km of the nominal distance) and of the drift classification that the run summary, the bag
analysis and the campaign report share.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

LATERAL_REQUIREMENT_M = 1.0
LONGITUDINAL_REQUIREMENT_M = 250e3

# The controller's burn reasons as its 'burn' diagnostic reports them.
NOMINAL_REASON = 'inner'      # inner threshold crossed on the acceleration side: the planned burn
CORRECTION_REASON = 'outer'   # outer threshold crossed moving outward: a correction


def lateral_met(max_lateral_m: float) -> bool:
    """Whether the largest lateral offset stayed inside the requirement disk."""
    return bool(max_lateral_m <= LATERAL_REQUIREMENT_M)


def longitudinal_met(max_abs_longitudinal_m: float) -> bool:
    """Whether the largest |z − d| stayed inside the longitudinal requirement."""
    return bool(max_abs_longitudinal_m <= LONGITUDINAL_REQUIREMENT_M)


@dataclass(frozen=True)
class Drifts:
    """The drifts of a run: the intervals between consecutive burn decisions.

    The drift before the first burn starts from the dispersed initial state, so it is not one.
    A drift is a correction drift when the burn that ends it is a correction; it is started by a
    correction when the burn that starts it is one.

    Attributes
    ----------
    start_s : numpy.ndarray
        Start of each drift (the burn that starts it), s.
    duration_s : numpy.ndarray
        Duration of each drift, s.
    started_by_correction, ended_by_correction : numpy.ndarray
        Boolean flags per drift.
    """

    start_s: np.ndarray
    duration_s: np.ndarray
    started_by_correction: np.ndarray
    ended_by_correction: np.ndarray

    @property
    def nominal_s(self) -> np.ndarray:
        """Durations of the drifts ended by a nominal burn."""
        out: np.ndarray = self.duration_s[~self.ended_by_correction]
        return out

    @property
    def corrected_s(self) -> np.ndarray:
        """Durations of the drifts ended by a correction burn."""
        out: np.ndarray = self.duration_s[self.ended_by_correction]
        return out

    def steady_nominal_s(self, settle_s: float) -> np.ndarray:
        """Durations of the nominal drifts that start at or after `settle_s`."""
        out: np.ndarray = self.duration_s[~self.ended_by_correction & (self.start_s >= settle_s)]
        return out


def classify_drifts(burn_times_s: Sequence[float], corrections: Sequence[bool]) -> Drifts:
    """Drifts between consecutive burns.

    Parameters
    ----------
    burn_times_s : sequence of float
        Burn decision times, ascending, s.
    corrections : sequence of bool
        Per burn, whether it was a correction (reason `CORRECTION_REASON`).

    Returns
    -------
    Drifts
        One entry per pair of consecutive burns.
    """
    t = np.asarray(burn_times_s, dtype=float)
    flags = np.asarray(corrections, dtype=bool)
    return Drifts(t[:-1], np.diff(t), flags[:-1], flags[1:])
