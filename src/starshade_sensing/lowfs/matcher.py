"""Least-squares matching of an equalised LOWFS image against the library.

With sub-grid refinement and the matcher's own error estimate.

1. Subtract the known mean background (dark + CIC), equalise: d̂ = d / mean(d).
2. Score s_j = d̂·L̂_j − ½|L̂_j|², so that SSD_j = |d̂ − L̂_j|² = |d̂|² − 2 s_j. Global search on the
   library's coarse sub-grid (every `COARSE_STRIDE`-th point per axis, a quarter of the images),
   then a hill-climb on the full grid in a (2·`FINE_HALF_WINDOW`+1)² window around the coarse best,
   recentred until the best point is inside the window. The SSD basin of the true solution is
   ~0.3 m wide, far wider than the 4 cm coarse step, so the coarse pass cannot miss it; it reads
   a quarter of the memory, which is what a match costs (the products are memory-bound).
   The products use einsum (numpy's own single-threaded SIMD loop) rather than BLAS: on a machine
   shared by a dozen nodes, a multi-threaded BLAS gemv was 3–10× slower than this.
3. Fit a quadratic surface to the 3×3 SSD values around the best grid point (6 coefficients,
   least squares) and take its minimum, clamped to ±1 grid step: this removes the grid floor.
4. Error estimate: the covariance of an unweighted least-squares fit under heteroscedastic noise
   (photon noise is brightest where the image is), the sandwich (JᵀJ)⁻¹ JᵀΣJ (JᵀJ)⁻¹, with J the
   image derivatives (central differences of the library at the match), Σ the per-pixel
   variance (model e⁻ + read² + dark + CIC, in equalised units), multiplied by the reduced χ² of
   the residual when above 1 (the image is not explained as well as noise allows: the offset may
   be outside the library, or the model is wrong). The residual is taken at the refined position
   by linearising the library image there.
5. Ambiguity: the best coarse score farther than `AMBIGUITY_RADIUS_M` from the match is an
   alternative solution; when its SSD exceeds the best by less than `AMBIGUITY_CHI2` in units of
   σ_n² (weak signal: ring patterns of distant offsets fit nearly as well), the covariance is
   inflated by the outer product of the separation, so the report covers both solutions instead
   of being a confident wrong value.
A best grid point on the library's border (true offset possibly outside the library), a
non-positive-definite surface or a reduced χ² above `MAX_REDUCED_CHI2` (no library image explains
the data, e.g. a shadow beyond the library seen at high SNR: a χ² of ~300 with an otherwise
~1 cm covariance) yields no match: the matcher does not guess.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .library import COARSE_STRIDE, Library

_U, _V = np.meshgrid([-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0])      # (row = y, col = x) in grid steps
_DESIGN = np.stack([np.ones(9), _U.ravel(), _V.ravel(), _U.ravel() ** 2, (_U * _V).ravel(),
                    _V.ravel() ** 2], axis=1)
_FIT = np.linalg.pinv(_DESIGN)                                 # (6, 9) least-squares solve
FINE_HALF_WINDOW = COARSE_STRIDE
#: Outside this distance from the best match a library image counts as an alternative solution
#: (about half the spot FWHM: the SSD basin of the true solution is that wide), m.
AMBIGUITY_RADIUS_M = 0.3
#: Δχ² below which an alternative is considered plausible. Blue 8th-mag Monte Carlo: gross
#: mismatches had Δχ² ≲ 11, correct matches Δχ² > 5.6 in 99 % of cases.
AMBIGUITY_CHI2 = 9.0
#: Correct matches gave reduced χ² ≤ 1.2 (red 6th to blue 8th mag, n_pix ≈ 790, so its own spread
#: is ±0.05); 2 leaves room for brighter stars' small model (linearisation) errors.
MAX_REDUCED_CHI2 = 2.0


@dataclass(frozen=True)
class Match:
    """One match: offset, its covariance, the estimated spot level, the residual's reduced χ²."""

    xy: np.ndarray              # (2,) m
    covariance: np.ndarray      # (2, 2) m², the matcher's own estimate
    peak_e: float               # electrons of a fully open pixel at the spot peak, estimated, e⁻
    reduced_chi2: float         # of the residual at the match (≈ 1 when only noise remains)


def _scores(library: Library, rows: np.ndarray, d_hat: np.ndarray) -> np.ndarray:
    scores: np.ndarray = np.einsum('ij,j->i', library.images[rows], d_hat) - library.half_norm2[rows]
    return scores


def _fine_search(library: Library, iy: int, ix: int, d_hat: np.ndarray) -> tuple[int, int]:
    """Hill-climb on the full grid from (iy, ix).

    Best point of a window, recentred until interior (or pinned against the library border).
    """
    n, h = library.grid.size, FINE_HALF_WINDOW
    for _ in range(n):
        ys = np.arange(max(iy - h, 0), min(iy + h, n - 1) + 1)
        xs = np.arange(max(ix - h, 0), min(ix + h, n - 1) + 1)
        rows = (ys[:, None] * n + xs[None, :]).ravel()
        by, bx = divmod(int(rows[np.argmax(_scores(library, rows, d_hat))]), n)
        interior_y = by not in (ys[0], ys[-1]) or by in (0, n - 1)
        interior_x = bx not in (xs[0], xs[-1]) or bx in (0, n - 1)
        if (by, bx) == (iy, ix) or (interior_y and interior_x):
            return by, bx
        iy, ix = by, bx
    raise AssertionError('hill-climb did not converge')


def match(library: Library, pixels_e: np.ndarray, background_e: float,
          background_var_e2: float) -> Match | None:
    """Match one image (kept pixels, e⁻) given the detector's mean background and its variance.

    The variance is that without signal. None when there is no signal or the best match is on
    the library's border or the SSD surface is not a minimum or no library image explains the
    data.
    """
    d = np.asarray(pixels_e, float) - background_e
    level = float(d.mean())
    if level <= 0.0:
        return None
    d_hat = (d / level).astype(np.float32)
    coarse = np.einsum('ij,j->i', library.coarse_images, d_hat) - library.half_norm2[library.coarse_rows]
    n = library.grid.size
    iy, ix = _fine_search(library, *divmod(int(library.coarse_rows[np.argmax(coarse)]), n), d_hat)
    if not (0 < ix < n - 1 and 0 < iy < n - 1):
        return None
    block = np.array([(iy + dv) * n + (ix + du) for dv in (-1, 0, 1) for du in (-1, 0, 1)])
    block_scores = _scores(library, block, d_hat).astype(float)
    ssd = float(d_hat @ d_hat) - 2.0 * block_scores
    c0, cu, cv, cuu, cuv, cvv = _FIT @ ssd
    hess = np.array([[2.0 * cuu, cuv], [cuv, 2.0 * cvv]])        # per step²
    if hess[0, 0] <= 0.0 or np.linalg.det(hess) <= 0.0:
        return None
    delta = np.clip(np.linalg.solve(hess, [-cu, -cv]), -1.0, 1.0)
    ssd_min = max(c0 + cu * delta[0] + cv * delta[1] + 0.5 * delta @ hess @ delta, 0.0)
    step = library.spec.step_m
    xy = np.array([library.grid[ix] + delta[0] * step, library.grid[iy] + delta[1] * step])
    sigma_n2 = ssd_min / (d.size - 2)
    centre = library.images[block[4]].astype(float)
    jac = np.stack([library.images[block[5]] - library.images[block[3]],
                    library.images[block[7]] - library.images[block[1]]], axis=1) / (2.0 * step)
    model = centre + jac @ (delta * step)
    var = (np.clip(model, 0.0, None) * level + background_var_e2) / level ** 2
    chi2 = float(np.sum((d_hat - model) ** 2 / var)) / (d.size - 2)
    if chi2 > MAX_REDUCED_CHI2:
        return None
    a_inv = np.linalg.inv(jac.T @ jac)
    cov = a_inv @ (jac.T @ (var[:, None] * jac)) @ a_inv * max(chi2, 1.0)
    cy, cx = library.coarse_iy, library.coarse_ix
    far = (cx - ix) ** 2 + (cy - iy) ** 2 > (AMBIGUITY_RADIUS_M / step) ** 2
    k = int(np.argmax(np.where(far, coarse, -np.inf)))
    if 2.0 * (block_scores[4] - coarse[k]) < AMBIGUITY_CHI2 * sigma_n2:
        sep = np.array([library.grid[cx[k]], library.grid[cy[k]]]) - xy
        cov = cov + np.outer(sep, sep)
    return Match(xy, cov, level / float(library.mean[block[4]]), chi2)
