"""Science bands of the starshade and the LOWFS sensing band of each (docs/lowfs.md).

Geometry per science band (seeds): blue 400–600 nm at z = 39 Mm, inner working angle 80 mas;
green 600–800 nm at 30 Mm, 102 mas; red 800–1000 nm at 25 Mm, 124 mas. The occulter's tip
radius is R = θ_IWA·z (≈ 15 m). The LOWFS senses a 100 nm band starting at the science band's
long-wavelength edge (the choice and its reasons: docs/lowfs.md, section 1).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._types import FloatArray

MAS_TO_RAD = np.pi / (180.0 * 3600.0 * 1000.0)
#: Width of the LOWFS sensing band, m (the wide end of the seeds' "50–100 nm filtered").
SENSING_BANDWIDTH_M = 100e-9
#: Wavelengths (equally spaced, trapezoid weights) over which the sensed shadow is averaged.
N_SENSING_WAVELENGTHS = 11


@dataclass(frozen=True)
class BandGeometry:
    """One science band: wavelengths, telescope–starshade distance and inner working angle.

    Parameters
    ----------
    name : str
        'blue', 'green' or 'red'.
    band_min_m, band_max_m : float
        Science band, m.
    distance_m : float
        Telescope–starshade distance z, m.
    iwa_mas : float
        Inner working angle, mas.
    """

    name: str
    band_min_m: float
    band_max_m: float
    distance_m: float
    iwa_mas: float

    @property
    def radius_m(self) -> float:
        """Occulter tip radius R = θ_IWA·z, m."""
        return self.iwa_mas * MAS_TO_RAD * self.distance_m

    @property
    def sensing_band_m(self) -> tuple[float, float]:
        """LOWFS sensing band (lowest, highest wavelength), m."""
        return self.band_max_m, self.band_max_m + SENSING_BANDWIDTH_M

    def sensing_wavelengths_m(self) -> FloatArray:
        """Equally spaced wavelengths spanning the sensing band, m."""
        lo, hi = self.sensing_band_m
        return np.linspace(lo, hi, N_SENSING_WAVELENGTHS)


BANDS: dict[str, BandGeometry] = {
    'blue': BandGeometry('blue', 400e-9, 600e-9, 39.0e6, 80.0),
    'green': BandGeometry('green', 600e-9, 800e-9, 30.0e6, 102.0),
    'red': BandGeometry('red', 800e-9, 1000e-9, 25.0e6, 124.0),
}
