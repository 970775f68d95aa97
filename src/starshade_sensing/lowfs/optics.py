"""The LOWFS sees the out-of-band shadow of the optimised occulter (docs/lowfs.md, section 2).

The occulter of each science band is the cached optimised profile
(`occulter.load_profile`); its field at the telescope is the Fresnel–Hankel integral of
`occulter.Profile.field`. The LOWFS senses the sensing band of `bands.BandGeometry` (100 nm
above the science band): the sensed intensity is the mean of the monochromatic intensities at
`bands.N_SENSING_WAVELENGTHS` equally spaced wavelengths, each weighted by the electrons it gives
per unit bandwidth (`photometry.electron_rate_density`, i.e. Vega spectrum × efficiency × QE) and
by its trapezoid weight. Intensity is relative to the unobstructed star (1 = no starshade).
"""
from __future__ import annotations

from functools import cache

import numpy as np

from . import occulter, photometry
from ._types import FloatArray
from .bands import BANDS, MAS_TO_RAD, N_SENSING_WAVELENGTHS, BandGeometry

__all__ = [
    'BANDS',
    'MAS_TO_RAD',
    'SENSING_NODES_PER_CELL',
    'BandGeometry',
    'intensity_profile',
    'sensing_weights',
    'spot_contrast',
    'spot_fwhm_m',
]

#: Gauss–Legendre nodes per 2 cm profile cell for the sensed shadow: the phase changes by
#: < 0.1 rad across a cell, so 2 nodes are converged far below the photon noise (a test checks 2
#: against 4 nodes).
SENSING_NODES_PER_CELL = 2


def _wavelengths(band: BandGeometry, sensing_band_m: tuple[float, float] | None) -> FloatArray:
    if sensing_band_m is None:
        return band.sensing_wavelengths_m()
    return np.linspace(sensing_band_m[0], sensing_band_m[1], N_SENSING_WAVELENGTHS)


def sensing_weights(band: BandGeometry, sensing_band_m: tuple[float, float] | None = None) -> FloatArray:
    """Normalised electron weights of the sensing wavelengths (sum 1).

    `sensing_band_m` replaces the band's sensing band (sensitivity studies only).
    """
    lams = _wavelengths(band, sensing_band_m)
    w = photometry.trapezoid_weights(lams) * photometry.electron_rate_density(lams)
    normalised: FloatArray = w / w.sum()
    return normalised


def intensity_profile(band: BandGeometry, rho_m: FloatArray,
                      sensing_band_m: tuple[float, float] | None = None,
                      profile: occulter.Profile | None = None) -> FloatArray:
    """Sensed shadow intensity I(ρ), electron-weighted over the sensing band.

    Parameters
    ----------
    band : BandGeometry
        The science band (its occulter and sensing band).
    rho_m : ndarray
        Distances from the shadow's centre, m.
    sensing_band_m : tuple of float, optional
        Replaces the band's sensing band (lowest, highest wavelength, m): sensitivity studies.
    profile : occulter.Profile, optional
        Replaces the band's shipped occulter: sensitivity studies.

    Returns
    -------
    ndarray
        Intensity relative to the unobstructed star, the shape of `rho_m`.
    """
    rho = np.asarray(rho_m, float)
    if profile is None:
        profile = occulter.load_profile(band.name)
    total = np.zeros(rho.size)
    for lam, w in zip(_wavelengths(band, sensing_band_m), sensing_weights(band, sensing_band_m), strict=True):
        u = profile.field(rho.ravel(), float(lam), band.distance_m, SENSING_NODES_PER_CELL)
        total += w * np.abs(u) ** 2
    return total.reshape(rho.shape)


@cache
def spot_contrast(band_name: str) -> float:
    """Peak intensity of the sensed central spot (ρ = 0) relative to the unobstructed star."""
    return float(intensity_profile(BANDS[band_name], np.array([0.0]))[0])


@cache
def spot_fwhm_m(band_name: str) -> float:
    """Full width at half maximum of the sensed central (Arago-like) spot, m.

    The first half-maximum crossing is bracketed on a 5 mm grid and located by bisection to
    1e-7 m.

    Raises
    ------
    ValueError
        When the sensed intensity does not fall to half its central value within 1.5 m.
    """
    band = BANDS[band_name]
    rho = np.linspace(0.0, 1.5, 301)
    prof = intensity_profile(band, rho)
    half = 0.5 * prof[0]
    below = np.nonzero(prof < half)[0]
    if below.size == 0:
        raise ValueError(f'{band_name}: no half-maximum crossing within 1.5 m')
    lo, hi = float(rho[below[0] - 1]), float(rho[below[0]])
    while hi - lo > 1e-7:
        mid = 0.5 * (lo + hi)
        if intensity_profile(band, np.array([mid]))[0] < half:
            hi = mid
        else:
            lo = mid
    return lo + hi
