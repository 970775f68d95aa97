"""Monte Carlo and analytic precision of the LOWFS image sensor (used by
scripts/lowfs_performance.py and by the tests that check the shipped conservative curve)."""
from __future__ import annotations

import time

import numpy as np

from . import optics, photometry
from .sensor import LowfsCamera, trustworthy


def spot_snr(cam: LowfsCamera) -> float:
    """SNR of the sensed spot inside its half-maximum radius for the camera's photon level."""
    fwhm = cam.renderer.fwhm_m
    rho = np.linspace(0.0, 0.5 * fwhm, 401)
    prof = optics.intensity_profile(cam.renderer.band, rho)
    area = float(photometry.trapezoid_weights(rho) @ (prof / prof[0] * 2.0 * np.pi * rho))
    return photometry.spot_snr(cam.peak_e, fwhm, area, cam.library.spec.pupil.pixel_m, cam.exposure_s)


def analytic_sigma_3_m(cam: LowfsCamera, c: float = np.pi) -> float:
    """3σ = 3·FWHM/(c·SNR) for the camera's photon level, m."""
    return 3.0 * photometry.analytic_sigma_m(spot_snr(cam), cam.renderer.fwhm_m, c)


def error_vs_radius(cam: LowfsCamera, radii: np.ndarray, trials: int, rng: np.random.Generator,
                    reject_sigma_3_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """For each radius (m), `trials` images at uniformly random azimuths. Returns per radius the
    3σ per axis of the delivered measurements as 3 × RMS (gross mismatches included) and robust
    (3 × 1.4826 × median absolute error, the core's σ), the fraction the sensor refused
    (`trustworthy`); and the mean time per simulated sample (render + noise + match), s."""
    sigma3, robust3, refused = np.empty(radii.size), np.empty(radii.size), np.empty(radii.size)
    t0, n_samples = time.perf_counter(), 0
    for i, r in enumerate(radii):
        errors, n_refused = [], 0
        for _ in range(trials):
            phi = rng.uniform(0.0, 2.0 * np.pi)
            xy = r * np.array([np.cos(phi), np.sin(phi)])
            m = cam.observe(xy, rng)
            n_samples += 1
            if not trustworthy(m, reject_sigma_3_m):
                n_refused += 1
                continue
            errors.append(m.xy - xy)
        e = np.asarray(errors)
        sigma3[i] = 3.0 * np.sqrt(np.mean(e ** 2)) if e.size else np.nan
        robust3[i] = 3.0 * 1.4826 * np.median(np.abs(e)) if e.size else np.nan
        refused[i] = n_refused / trials
    return sigma3, robust3, refused, (time.perf_counter() - t0) / n_samples
