"""Monte Carlo and analytic precision of the LOWFS image sensor.

Used by scripts/lowfs_performance.py and the LOWFS tests.
"""
from __future__ import annotations

import time

import numpy as np

from . import optics, photometry
from .bands import N_SENSING_WAVELENGTHS, BandGeometry
from .sensor import LowfsCamera, trustworthy


def spot_snr_for(band: BandGeometry, peak_e: float, pixel_m: float, exposure_s: float) -> float:
    """SNR of the band's sensed spot inside its half-maximum radius (`photometry.spot_snr`).

    For `peak_e` electrons in a fully open pixel at the peak.
    """
    fwhm = optics.spot_fwhm_m(band.name)
    rho = np.linspace(0.0, 0.5 * fwhm, 401)
    prof = optics.intensity_profile(band, rho)
    area = float(photometry.trapezoid_weights(rho) @ (prof / prof[0] * 2.0 * np.pi * rho))
    return photometry.spot_snr(peak_e, fwhm, area, pixel_m, exposure_s)


def spot_snr(cam: LowfsCamera) -> float:
    """SNR of the sensed spot inside its half-maximum radius for the camera's photon level."""
    return spot_snr_for(cam.renderer.band, cam.peak_e, cam.library.spec.pupil.pixel_m, cam.exposure_s)


def analytic_sigma_3_m(cam: LowfsCamera, c: float = np.pi) -> float:
    """3σ = 3·FWHM/(c·SNR) for the camera's photon level, m."""
    return 3.0 * photometry.analytic_sigma_m(spot_snr(cam), cam.renderer.fwhm_m, c)


def error_vs_radius(cam: LowfsCamera, radii: np.ndarray, trials: int, rng: np.random.Generator,
                    reject_sigma_3_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Monte Carlo error versus radius.

    For each radius (m), `trials` images at uniformly random azimuths. Returns per radius the
    3σ per axis of the delivered measurements as 3 × RMS (gross mismatches included) and robust
    (3 × 1.4826 × median absolute error, the core's σ), the fraction the sensor refused
    (`trustworthy`); and the mean time per simulated sample (render + noise + match), s.
    """
    sigma3, robust3, refused = np.empty(radii.size), np.empty(radii.size), np.empty(radii.size)
    t0, n_samples = time.perf_counter(), 0
    for i, r in enumerate(radii):
        errors, n_refused = [], 0
        for _ in range(trials):
            phi = rng.uniform(0.0, 2.0 * np.pi)
            xy = r * np.array([np.cos(phi), np.sin(phi)])
            m = cam.observe(xy, rng)
            n_samples += 1
            if m is None or not trustworthy(m, reject_sigma_3_m):
                n_refused += 1
                continue
            errors.append(m.xy - xy)
        e = np.asarray(errors)
        sigma3[i] = 3.0 * np.sqrt(np.mean(e ** 2)) if e.size else np.nan
        robust3[i] = 3.0 * 1.4826 * np.median(np.abs(e)) if e.size else np.nan
        refused[i] = n_refused / trials
    return sigma3, robust3, refused, (time.perf_counter() - t0) / n_samples


def analytic_case(band: BandGeometry, magnitude: float, sensing_band_m: tuple[float, float],
                  pixel_m: float = 0.075, exposure_s: float = 1.0) -> dict[str, float | None]:
    """Analytic precision of the band's occulter sensed in `sensing_band_m` (sensitivity study).

    Parameters
    ----------
    band : BandGeometry
        Science band (its occulter and distance).
    magnitude : float
        Star magnitude.
    sensing_band_m : tuple of float
        Sensing band (lowest, highest wavelength), m.
    pixel_m, exposure_s : float
        Pupil-plane pixel size (m) and exposure (s).

    Returns
    -------
    dict
        spot_contrast, spot_peak_e, fwhm_m, analytic_3sigma_cm (c = π), analytic_3sigma_c2_cm;
        the last three None when the sensed shadow has no central spot (no half-maximum crossing
        within 1.5 m).
    """
    rho = np.linspace(0.0, 1.5, 751)
    prof = optics.intensity_profile(band, rho, sensing_band_m)
    lams = np.linspace(sensing_band_m[0], sensing_band_m[1], N_SENSING_WAVELENGTHS)
    peak_e = (photometry.unobstructed_electrons_per_m2(band, magnitude, exposure_s, lams)
              * float(prof[0]) * pixel_m ** 2)
    out: dict[str, float | None] = {'spot_contrast': float(prof[0]), 'spot_peak_e': peak_e,
                                    'fwhm_m': None, 'analytic_3sigma_cm': None, 'analytic_3sigma_c2_cm': None}
    below = np.nonzero(prof < 0.5 * prof[0])[0]
    if below.size == 0 or np.any(np.diff(prof[:below[0] + 1]) > 0.0):
        return out
    i = int(below[0])
    fwhm = float(2.0 * (rho[i - 1] + (0.5 * prof[0] - prof[i - 1]) * (rho[i] - rho[i - 1]) / (prof[i] - prof[i - 1])))
    inner = rho <= 0.5 * fwhm
    area = float(photometry.trapezoid_weights(rho[inner]) @ (prof[inner] / prof[0] * 2.0 * np.pi * rho[inner]))
    snr = photometry.spot_snr(peak_e, fwhm, area, pixel_m, exposure_s)
    out['fwhm_m'] = fwhm
    out['analytic_3sigma_cm'] = 300.0 * photometry.analytic_sigma_m(snr, fwhm, np.pi)
    out['analytic_3sigma_c2_cm'] = 300.0 * photometry.analytic_sigma_m(snr, fwhm, 2.0)
    return out
