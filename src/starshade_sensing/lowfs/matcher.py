"""Least-squares matching of an equalised LOWFS image against the library, with sub-grid refinement
and the matcher's own error estimate.

1. Subtract the known mean background (dark + CIC), equalise: d̂ = d / mean(d).
2. SSD_j = |d̂ − L̂_j|² = |d̂|² − 2(d̂·L̂_j − ½|L̂_j|²) for every library image L̂_j (one float32
   matrix-vector product), best grid point j*.
3. Fit a quadratic surface to the 3×3 SSD values around j* (6 coefficients, least squares) and take
   its minimum, clamped to ±1 grid step: this removes the 2 cm grid floor.
4. Error estimate (Gauss–Newton): near the minimum SSD ≈ SSD_min + δᵀ(H/2)δ with H = 2JᵀJ, so the
   least-squares covariance σ_n²(JᵀJ)⁻¹ = 2σ_n²H⁻¹, with the per-pixel residual variance
   σ_n² = SSD_min/(n_pix − 2) (which also absorbs any model mismatch).
5. Ambiguity: the best library score farther than `AMBIGUITY_RADIUS_M` from the best match is an
   alternative solution; when its SSD exceeds the best by less than `AMBIGUITY_CHI2` in units of
   σ_n² (weak signal: ring patterns of distant offsets fit nearly as well), the covariance is
   inflated by the outer product of the separation, so the report covers both solutions instead
   of being a confident wrong value.
A best grid point on the library's border (true offset possibly outside the library) or a
non-positive-definite surface yields no match: the matcher does not guess.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .library import Library

_U, _V = np.meshgrid([-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0])      # (row = y, col = x) in grid steps
_DESIGN = np.stack([np.ones(9), _U.ravel(), _V.ravel(), _U.ravel() ** 2, (_U * _V).ravel(),
                    _V.ravel() ** 2], axis=1)
_FIT = np.linalg.pinv(_DESIGN)                                 # (6, 9) least-squares solve
#: Outside this distance from the best match a library image counts as an alternative solution
#: (about half the spot FWHM: the SSD basin of the true solution is that wide), m.
AMBIGUITY_RADIUS_M = 0.3
#: Δχ² below which an alternative is considered plausible. Blue 8th-mag Monte Carlo: gross
#: mismatches had Δχ² ≲ 11, correct matches Δχ² > 5.6 in 99 % of cases.
AMBIGUITY_CHI2 = 9.0


@dataclass(frozen=True)
class Match:
    xy: np.ndarray              # (2,) m
    covariance: np.ndarray      # (2, 2) m², the matcher's own estimate
    signal_mean_e: float        # mean background-subtracted signal per kept pixel, e⁻
    peak_e: float               # brightest pixel of the matched noiseless image at that level, e⁻


def match(library: Library, pixels_e: np.ndarray, background_e: float) -> Match | None:
    """Match one image (kept pixels, e⁻). None when there is no signal or the best match is on the
    library's border or the SSD surface is not a minimum."""
    d = np.asarray(pixels_e, float) - background_e
    level = float(d.mean())
    if level <= 0.0:
        return None
    d_hat = (d / level).astype(np.float32)
    scores = library.images @ d_hat - library.half_norm2
    j = int(np.argmax(scores))
    n = library.grid.size
    iy, ix = divmod(j, n)
    if not (0 < ix < n - 1 and 0 < iy < n - 1):
        return None
    block = np.array([(iy + dv) * n + (ix + du) for dv in (-1, 0, 1) for du in (-1, 0, 1)])
    ssd = float(d_hat @ d_hat) - 2.0 * scores[block].astype(float)
    c0, cu, cv, cuu, cuv, cvv = _FIT @ ssd
    hess = np.array([[2.0 * cuu, cuv], [cuv, 2.0 * cvv]])        # per step²
    if hess[0, 0] <= 0.0 or np.linalg.det(hess) <= 0.0:
        return None
    delta = np.clip(np.linalg.solve(hess, [-cu, -cv]), -1.0, 1.0)
    ssd_min = max(c0 + cu * delta[0] + cv * delta[1] + 0.5 * delta @ hess @ delta, 0.0)
    step = library.spec.step_m
    xy = np.array([library.grid[ix] + delta[0] * step, library.grid[iy] + delta[1] * step])
    sigma_n2 = ssd_min / (d.size - 2)
    cov = 2.0 * sigma_n2 * np.linalg.inv(hess) * step ** 2
    far = (library.grid_ix - ix) ** 2 + (library.grid_iy - iy) ** 2 > (AMBIGUITY_RADIUS_M / step) ** 2
    k = int(np.flatnonzero(far)[np.argmax(scores[far])])
    if 2.0 * (scores[j] - scores[k]) < AMBIGUITY_CHI2 * sigma_n2:
        ky, kx = divmod(k, n)
        sep = np.array([library.grid[kx], library.grid[ky]]) - xy
        cov = cov + np.outer(sep, sep)
    return Match(xy, cov, level, level * float(library.peak[j] / library.mean[j]))
