"""Photon budget and EMCCD detector of the LOWFS pupil camera.

Electrons per pixel at the central spot's peak, for a star of magnitude m (Vega system, magnitude
in the sensing band, i.e. an A0V-coloured star):
    N_peak = Φ₀(λc) · 10^(−0.4 m) · Δλ · A_pix · η · t · C_band
- Φ₀(λ): Vega photon flux density, photons s⁻¹ cm⁻² Å⁻¹, log-interpolated between the
  Johnson–Cousins–Glass zero points of Bessell, Castelli & Plez (1998, A&A 333, 231): V 0.545 µm
  3.631e-9, R 0.641 µm 2.177e-9, I 0.798 µm 1.126e-9, J 1.22 µm 3.15e-10 erg s⁻¹ cm⁻² Å⁻¹.
- Δλ: sensing bandwidth (`optics`, 10 % of 1.2 × the band's longest wavelength), Å.
- A_pix: pupil-plane pixel area, (7.5 cm)² = 56.25 cm².
- η = `EFFICIENCY`: telescope + coronagraph optics to the LOWFS (with the seeds' extra 10 % loss)
  × detector QE. The seeds take it from the coronagraph designers without a number; 0.2 assumed.
- C_band = `SPOT_PEAK_CONTRAST`: the out-of-band spot's peak intensity relative to the
  unobstructed star. Our radially symmetric hypergaussian gives only ~1e-7 (`Renderer.peak_intensity`);
  the flight petal design leaks far more out of band (seeds: the shadow "brightens substantially
  (~10⁶)" outside the band) and the seeds do not give its value per band. We therefore infer C_band
  from the milestone's own analytic column (3σ = 1.6 / 3.9 / 6.1 cm for red 10th / green 8th /
  blue 8th mag) through the analytic formula below, i.e. the analytic column is matched by
  construction and the image-matching Monte Carlo is the independent result. (The inferred red
  value, 0.15, is far brighter than the others: the milestone's red budget evidently differs from
  blue/green by more than magnitude and band; we report this rather than hide it.)

Analytic precision (seeds: σ = FWHM/(c·SNR), c = π, the theoretical limit): SNR of the spot
within its half-maximum radius on an unobstructed aperture, S/√(S + n_pix·σ_bg²), with S the
spot electrons inside that radius, n_pix the pixels it covers and σ_bg² = read² + dark·t + CIC.

Detector (e2v CCD201 EMCCD, seeds): Poisson(signal + dark·t + CIC) + N(0, read²), read 2 e⁻,
dark 1.5e-4 e⁻/px/s, CIC 0.02 e⁻/px/frame; the known mean dark + CIC is subtracted before matching.
"""
from __future__ import annotations

import numpy as np

from . import optics

H_ERG_S = 6.62607015e-27
C_ANGSTROM_S = 2.99792458e18
_VEGA_UM = np.array([0.545, 0.641, 0.798, 1.22])
_VEGA_FLAMBDA = np.array([3.631e-9, 2.177e-9, 1.126e-9, 3.15e-10])   # erg s⁻¹ cm⁻² Å⁻¹

EFFICIENCY = 0.2
# inferred as described above (peak ≈ 5.1 / 9.4 / 40 e⁻ at blue 8 / green 8 / red 10 mag, 1 s)
SPOT_PEAK_CONTRAST = {'blue': 1.78e-3, 'green': 4.40e-3, 'red': 0.148}
ANALYTIC_C = np.pi

READ_NOISE_E = 2.0
DARK_E_PER_S = 1.5e-4
CIC_E = 0.02


def vega_photon_flux(wavelength_m: float) -> float:
    """Φ₀: photons s⁻¹ cm⁻² Å⁻¹ of a magnitude-0 (Vega) star at `wavelength_m`."""
    lam_a = _VEGA_UM * 1e4
    photons = _VEGA_FLAMBDA * lam_a / (H_ERG_S * C_ANGSTROM_S)
    return float(np.exp(np.interp(np.log(wavelength_m * 1e10), np.log(lam_a), np.log(photons))))


def unobstructed_electrons_per_m2(band: str, magnitude: float, exposure_s: float) -> float:
    """Electrons per m² of pupil in one exposure from the unobstructed star (η applied)."""
    geo = optics.BANDS[band]
    return (vega_photon_flux(geo.sensing_center_m) * 10.0 ** (-0.4 * magnitude)
            * geo.sensing_bandwidth_m * 1e10 * 1e4 * EFFICIENCY * exposure_s)


def background_variance_e2(exposure_s: float) -> float:
    """Per-pixel variance without signal: read² + dark + CIC, e⁻²."""
    return READ_NOISE_E ** 2 + DARK_E_PER_S * exposure_s + CIC_E


def background_mean_e(exposure_s: float) -> float:
    return DARK_E_PER_S * exposure_s + CIC_E


def peak_electrons_from_magnitude(band: str, magnitude: float, exposure_s: float, pixel_m: float) -> float:
    """Electrons in a fully open pixel at the spot peak."""
    return unobstructed_electrons_per_m2(band, magnitude, exposure_s) * SPOT_PEAK_CONTRAST[band] * pixel_m ** 2


def peak_electrons_from_snr(snr: float, exposure_s: float) -> float:
    """Spot-peak electrons giving per-pixel SNR `snr`: N/√(N + σ_bg²) = snr."""
    bg = background_variance_e2(exposure_s)
    return 0.5 * (snr * snr + snr * np.sqrt(snr * snr + 4.0 * bg))


def analytic_sigma_m(peak_e: float, fwhm_m: float, spot_area_rel_m2: float, pixel_m: float,
                     exposure_s: float) -> float:
    """σ = FWHM/(c·SNR), m. `spot_area_rel_m2` = ∫ I/I_peak dA inside the half-maximum radius."""
    signal = peak_e * spot_area_rel_m2 / pixel_m ** 2
    n_pix = np.pi * (0.5 * fwhm_m) ** 2 / pixel_m ** 2
    snr = signal / np.sqrt(signal + n_pix * background_variance_e2(exposure_s))
    return fwhm_m / (ANALYTIC_C * snr)


def emccd_read(expected_e: np.ndarray, exposure_s: float, rng: np.random.Generator) -> np.ndarray:
    """One noisy frame, e⁻, from the expected signal electrons per pixel."""
    lam = np.asarray(expected_e, float) + background_mean_e(exposure_s)
    return rng.poisson(lam) + rng.normal(0.0, READ_NOISE_E, lam.shape)
