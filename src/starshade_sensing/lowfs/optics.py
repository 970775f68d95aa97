"""Out-of-band shadow of an apodized starshade at the telescope (DESIGN.md section 5).

Geometry per science band (seeds): blue 400–600 nm at z = 39 Mm, IWA 80 mas; green 600–800 nm at
30 Mm, 102 mas; red 800–1000 nm at 25 Mm, 124 mas. Occulter radius R = θ_IWA·z (≈ 15 m). The
starshade is modelled as a radially symmetric hypergaussian: A(r) = 1 for r < a,
exp(−((r − a)/b)⁶) beyond, a = b = R/2, truncated where A < 1e-12 (r ≈ 1.37 R). Petals are not
modelled: the sensor works on the out-of-band central spot and rings, which a radially symmetric
apodization reproduces.

Field at lateral distance ρ behind the occulter (Fresnel, the occulter's opaque part subtracted
from the unobstructed unit plane wave):
    U(ρ) = 1 − (2π/(iλz)) e^{iπρ²/(λz)} ∫₀^{r_max} A(r) J₀(2πrρ/(λz)) e^{iπr²/(λz)} r dr,
evaluated by Gauss–Legendre quadrature on panels ≤ 1 m wide with 16 nodes (converged to ~1e-13).

The LOWFS senses out of band: centre wavelength 1.2 × the band's longest wavelength, 10 %
fractional bandwidth (seeds' SLATE table: flight light is "50–100 nm filtered"), intensity
averaged over `N_WAVELENGTHS` equally spaced wavelengths with equal photon weight. Intensity is
relative to the unobstructed star (1 = no starshade).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import j0

MAS_TO_RAD = np.pi / (180.0 * 3600.0 * 1000.0)
N_WAVELENGTHS = 7
SENSING_WAVELENGTH_FACTOR = 1.2     # × the band's longest wavelength
SENSING_FRACTIONAL_BANDWIDTH = 0.10
_PANEL_M = 1.0
_NODES = 16


@dataclass(frozen=True)
class BandGeometry:
    name: str
    band_min_m: float           # science band, m
    band_max_m: float
    distance_m: float           # telescope–starshade distance z, m
    iwa_mas: float              # inner working angle, mas

    @property
    def radius_m(self) -> float:
        """Occulter radius R = θ_IWA·z, m."""
        return self.iwa_mas * MAS_TO_RAD * self.distance_m

    @property
    def sensing_center_m(self) -> float:
        return SENSING_WAVELENGTH_FACTOR * self.band_max_m

    @property
    def sensing_bandwidth_m(self) -> float:
        return SENSING_FRACTIONAL_BANDWIDTH * self.sensing_center_m

    def sensing_wavelengths_m(self) -> np.ndarray:
        half = 0.5 * self.sensing_bandwidth_m
        return np.linspace(self.sensing_center_m - half, self.sensing_center_m + half, N_WAVELENGTHS)


BANDS: dict[str, BandGeometry] = {
    'blue': BandGeometry('blue', 400e-9, 600e-9, 39.0e6, 80.0),
    'green': BandGeometry('green', 600e-9, 800e-9, 30.0e6, 102.0),
    'red': BandGeometry('red', 800e-9, 1000e-9, 25.0e6, 124.0),
}


def apodization(r: np.ndarray, radius_m: float) -> np.ndarray:
    """Hypergaussian transmission-of-the-occulter profile A(r) (1 = opaque), a = b = R/2."""
    a = b = 0.5 * radius_m
    x = np.clip((np.asarray(r, float) - a) / b, 0.0, None)
    return np.exp(-x ** 6)


def apodization_extent_m(radius_m: float) -> float:
    """Radius beyond which A < 1e-12 (the occulter is truncated there), m."""
    a = b = 0.5 * radius_m
    return a + b * np.log(1e12) ** (1.0 / 6.0)


def _quadrature(r_max: float) -> tuple[np.ndarray, np.ndarray]:
    n_panels = int(np.ceil(r_max / _PANEL_M))
    x, w = np.polynomial.legendre.leggauss(_NODES)
    edges = np.linspace(0.0, r_max, n_panels + 1)
    half = 0.5 * np.diff(edges)
    mid = 0.5 * (edges[1:] + edges[:-1])
    nodes = (mid[:, None] + half[:, None] * x[None, :]).ravel()
    weights = (half[:, None] * w[None, :]).ravel()
    return nodes, weights


def field(rho_m: np.ndarray, wavelength_m: float, distance_m: float, radius_m: float) -> np.ndarray:
    """Complex field U(ρ) behind the occulter, unobstructed = 1."""
    rho = np.asarray(rho_m, float)
    r, w = _quadrature(apodization_extent_m(radius_m))
    lz = wavelength_m * distance_m
    kernel = w * apodization(r, radius_m) * r * np.exp(1j * np.pi * r * r / lz)
    out = np.empty(rho.shape, complex)
    flat_rho, flat_out = rho.ravel(), out.ravel()
    for start in range(0, flat_rho.size, 2048):      # bounded memory: 2048 × ~350 nodes at a time
        chunk = flat_rho[start:start + 2048]
        integral = j0(2.0 * np.pi * chunk[:, None] * r[None, :] / lz) @ kernel
        flat_out[start:start + 2048] = 1.0 - (2.0 * np.pi / (1j * lz)) * np.exp(
            1j * np.pi * chunk * chunk / lz) * integral
    return out


def intensity_profile(band: BandGeometry, rho_m: np.ndarray) -> np.ndarray:
    """Shadow intensity I(ρ) averaged over the sensing band (relative to the unobstructed star)."""
    lams = band.sensing_wavelengths_m()
    total = np.zeros(np.shape(rho_m))
    for lam in lams:
        total += np.abs(field(rho_m, lam, band.distance_m, band.radius_m)) ** 2
    return total / len(lams)


def spot_fwhm_m(band: BandGeometry) -> float:
    """Full width at half maximum of the central (Arago-like) spot of `intensity_profile`, m."""
    rho = np.linspace(0.0, 1.0, 2001)
    prof = intensity_profile(band, rho)
    below = np.nonzero(prof < 0.5 * prof[0])[0][0]
    # linear interpolation of the half-maximum crossing between samples below-1 and below
    r0, r1, p0, p1 = rho[below - 1], rho[below], prof[below - 1], prof[below]
    return 2.0 * (r0 + (0.5 * prof[0] - p0) * (r1 - r0) / (p1 - p0))
