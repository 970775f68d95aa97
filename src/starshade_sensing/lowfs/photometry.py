"""Photon budget and EMCCD detector of the LOWFS pupil camera (docs/lowfs.md, section 3).

Electrons per second per m² of pupil from the unobstructed star of magnitude m (Vega system; an
A0V star has the same magnitude in every band):
    N = 10^(−0.4 m) ∫_band Φ_Vega(λ) · η_optics · QE(λ) dλ,
the integral by the trapezoid rule on the sensing wavelengths (the same weights as the image).
- Φ_Vega(λ): photon flux density of a magnitude-0 star, log-interpolated between the
  Johnson–Cousins–Glass zero points of Bessell, Castelli & Plez (1998, A&A 333, 231, table A2).
- η_optics = `OPTICS_EFFICIENCY`: 20 protected-silver reflections at 0.98, 4 AR-coated lens
  and window surfaces at 0.99, the band filter at 0.95, and the seeds' further 10 % loss.
- QE(λ) = `QE_CURVE`: a back-illuminated standard-silicon EMCCD (the seeds' e2v CCD201) with a
  midband AR coating, approximate typical values, linearly interpolated.
The electrons at the spot then follow from the sensed spot contrast (`optics.spot_contrast`):
nothing here is fitted to the milestone.

Analytic precision (seeds): σ = FWHM/(c·SNR), c = π (the theoretical limit) or c = 2 (the
Kepler mission's usage), with the SNR of the spot inside its half-maximum radius on an
unobstructed aperture, S/√(S + n_pix·σ_bg²): S the spot electrons inside that radius, n_pix the
pixels it covers, σ_bg² = read² + dark·t + CIC.

Detector (e2v CCD201 EMCCD, seeds): Poisson(signal + dark·t + CIC) + N(0, read²), read 2 e⁻,
dark 1.5e-4 e⁻/px/s, CIC 0.02 e⁻/px/frame; the known mean dark + CIC is subtracted before matching.
"""
from __future__ import annotations

import numpy as np

from ._types import FloatArray
from .bands import BandGeometry

H_ERG_S = 6.62607015e-27
C_ANGSTROM_S = 2.99792458e18
#: Bessell, Castelli & Plez (1998) zero points: V, R, I, J effective wavelengths (µm) and
#: f_λ of a magnitude-0 star (erg s⁻¹ cm⁻² Å⁻¹).
VEGA_UM = np.array([0.545, 0.641, 0.798, 1.22])
VEGA_FLAMBDA = np.array([3.631e-9, 2.177e-9, 1.126e-9, 3.15e-10])
#: Telescope + coronagraph optics to the LOWFS camera (docs/lowfs.md, section 3).
OPTICS_EFFICIENCY = 0.98 ** 20 * 0.99 ** 4 * 0.95 * 0.90
#: Detector quantum efficiency: wavelength (µm), QE.
QE_CURVE = (np.array([0.50, 0.60, 0.70, 0.80, 0.90, 1.00, 1.10]),
            np.array([0.80, 0.90, 0.88, 0.70, 0.40, 0.12, 0.02]))
ANALYTIC_C = {'pi': np.pi, '2': 2.0}

READ_NOISE_E = 2.0
DARK_E_PER_S = 1.5e-4
CIC_E = 0.02


def trapezoid_weights(x: FloatArray) -> FloatArray:
    """Weights w with Σ w·f(x) the trapezoid rule on the sorted abscissae `x`."""
    h = np.diff(np.asarray(x, float))
    w = np.zeros(h.size + 1)
    w[:-1] += 0.5 * h
    w[1:] += 0.5 * h
    return w


def vega_photon_flux(wavelength_m: FloatArray) -> FloatArray:
    """Φ₀: photons s⁻¹ cm⁻² Å⁻¹ of a magnitude-0 (Vega) star."""
    lam_a = VEGA_UM * 1e4
    photons = VEGA_FLAMBDA * lam_a / (H_ERG_S * C_ANGSTROM_S)
    log_lam = np.log(np.asarray(wavelength_m, float) * 1e10)
    flux: FloatArray = np.exp(np.interp(log_lam, np.log(lam_a), np.log(photons)))
    return flux


def quantum_efficiency(wavelength_m: FloatArray) -> FloatArray:
    """Detector QE at `wavelength_m` (linear interpolation of `QE_CURVE`)."""
    qe: FloatArray = np.interp(np.asarray(wavelength_m, float) * 1e6, *QE_CURVE)
    return qe


def electron_rate_density(wavelength_m: FloatArray) -> FloatArray:
    """Electrons s⁻¹ m⁻² per m of bandwidth at the detector from a magnitude-0 star."""
    rate: FloatArray = (vega_photon_flux(wavelength_m) * 1e4 * 1e10 * OPTICS_EFFICIENCY
                        * quantum_efficiency(wavelength_m))
    return rate


def unobstructed_electrons_per_m2(band: BandGeometry, magnitude: float, exposure_s: float,
                                  wavelengths_m: FloatArray | None = None) -> float:
    """Electrons per m² of pupil in one exposure from the unobstructed star.

    Over the sensing band's wavelengths (or over `wavelengths_m`, for sensitivity studies).
    """
    lams = band.sensing_wavelengths_m() if wavelengths_m is None else np.asarray(wavelengths_m, float)
    per_mag0 = float(trapezoid_weights(lams) @ electron_rate_density(lams))
    return float(per_mag0 * 10.0 ** (-0.4 * magnitude) * exposure_s)


def background_variance_e2(exposure_s: float) -> float:
    """Per-pixel variance without signal: read² + dark + CIC, e⁻²."""
    return READ_NOISE_E ** 2 + DARK_E_PER_S * exposure_s + CIC_E


def background_mean_e(exposure_s: float) -> float:
    """Mean per-pixel electrons without signal: dark + CIC, e⁻."""
    return DARK_E_PER_S * exposure_s + CIC_E


def peak_electrons_from_snr(snr: float, exposure_s: float) -> float:
    """Spot-peak electrons giving per-pixel SNR `snr`: N/√(N + σ_bg²) = snr."""
    bg = background_variance_e2(exposure_s)
    return float(0.5 * (snr * snr + snr * np.sqrt(snr * snr + 4.0 * bg)))


def spot_snr(peak_e: float, fwhm_m: float, spot_area_rel_m2: float, pixel_m: float,
             exposure_s: float) -> float:
    """SNR of the spot inside its half-maximum radius on an unobstructed aperture.

    Parameters
    ----------
    peak_e : float
        Electrons of a fully open pixel at the spot peak.
    fwhm_m : float
        Spot full width at half maximum, m.
    spot_area_rel_m2 : float
        ∫ I/I_peak dA inside the half-maximum radius, m².
    pixel_m : float
        Pupil-plane pixel size, m.
    exposure_s : float
        Exposure, s.

    Returns
    -------
    float
        S/√(S + n_pix·σ_bg²).
    """
    signal = peak_e * spot_area_rel_m2 / pixel_m ** 2
    n_pix = np.pi * (0.5 * fwhm_m) ** 2 / pixel_m ** 2
    return float(signal / np.sqrt(signal + n_pix * background_variance_e2(exposure_s)))


def analytic_sigma_m(snr: float, fwhm_m: float, c: float) -> float:
    """σ = FWHM/(c·SNR), m."""
    return fwhm_m / (c * snr)


def emccd_read(expected_e: FloatArray, exposure_s: float, rng: np.random.Generator) -> FloatArray:
    """One noisy frame, e⁻, from the expected signal electrons per pixel."""
    lam = np.asarray(expected_e, float) + background_mean_e(exposure_s)
    frame: FloatArray = rng.poisson(lam) + rng.normal(0.0, READ_NOISE_E, lam.shape)
    return frame
