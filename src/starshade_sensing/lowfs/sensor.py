"""The LOWFS image-matching shear model used by `ShearSensor` (`sensor_model: image`).

Per sample: render the noiseless pupil image at the TRUE offset (exactly, not from the library
grid), scale to electrons (star magnitude through the photon budget and the sensed spot
contrast, or a given spot SNR; `photometry`), add EMCCD noise, match
against the cached library (`matcher`). The reported covariance is the matcher's own estimate.
No measurement (None) is reported when the sensor cannot trust the match: no match (border of the
library, no minimum), the spot-peak level estimated below `MIN_PEAK_E`, or the estimated
3σ error above `reject_sigma_3_m`.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..config import ShearConfig
from . import photometry
from .library import Library, LibrarySpec, Renderer, load_or_build
from .matcher import Match, match
from .pupil import PupilGeometry

#: Below ~3 e⁻ at the spot peak the matcher breaks down (docs/design.md section 5; our Monte Carlo at
#: 2.6 e⁻ gave occasional gross mismatches with a small covariance). The peak is estimated from
#: the image itself (its mean signal over the matched library image's mean, in spot-peak units),
#: so it measures the star's brightness even when the obscuration hides the spot.
MIN_PEAK_E = 3.0
#: Offsets rendered beyond the library edge (the shadow profile is tabulated that far), m.
RENDER_MARGIN_M = 1.0


@dataclass
class LowfsCamera:
    """Library, renderer and photon level of one configuration."""

    renderer: Renderer
    library: Library
    peak_e: float           # electrons in a fully open pixel at the spot peak
    exposure_s: float
    library_built: bool     # True when this instance built (not loaded) the library

    @classmethod
    def create(cls, band: str, extent_m: float, step_m: float, cache_dir: Path | str, exposure_s: float,
               star_magnitude: float, spot_snr: float, pupil: PupilGeometry | None = None) -> LowfsCamera:
        """Make the renderer, library (cached) and photon level of one configuration.

        The photon level is the star magnitude's (photon budget × sensed spot contrast) unless
        `spot_snr` > 0 sets the spot peak's SNR per pixel directly. `pupil` defaults to
        `PupilGeometry()`.
        """
        pupil = PupilGeometry() if pupil is None else pupil
        renderer = Renderer(band, pupil, extent_m + RENDER_MARGIN_M)
        library, built = load_or_build(LibrarySpec(band, extent_m, step_m, pupil), renderer, Path(cache_dir))
        if spot_snr > 0.0:
            peak = photometry.peak_electrons_from_snr(spot_snr, exposure_s)
        else:
            peak = (photometry.unobstructed_electrons_per_m2(renderer.band, star_magnitude, exposure_s)
                    * renderer.peak_intensity * pupil.pixel_m ** 2)
        return cls(renderer, library, peak, exposure_s, built)

    def in_render_range(self, xy: np.ndarray) -> bool:
        """Return True when the shadow at offset `xy` lies within the rendered range."""
        return bool(np.all(np.abs(xy) <= self.library.spec.extent_m + RENDER_MARGIN_M))

    def expected_image_e(self, xy: np.ndarray) -> np.ndarray:
        """Noiseless signal electrons of the kept pixels for the starshade at offset xy, m."""
        image: np.ndarray = self.renderer.render(np.asarray(xy, float).reshape(1, 2))[0] * self.peak_e
        return image

    def observe(self, xy: np.ndarray, rng: np.random.Generator) -> Match | None:
        """Noisy frame at offset xy, matched; None when the matcher refuses."""
        frame = photometry.emccd_read(self.expected_image_e(xy), self.exposure_s, rng)
        return match(self.library, frame, photometry.background_mean_e(self.exposure_s),
                     photometry.background_variance_e2(self.exposure_s))


def trustworthy(m: Match | None, reject_sigma_3_m: float) -> bool:
    """Apply the sensor's acceptance rule: a match, a spot bright enough, a small error estimate."""
    return (m is not None and m.peak_e >= MIN_PEAK_E
            and 3.0 * np.sqrt(np.linalg.eigvalsh(m.covariance)[-1]) <= reject_sigma_3_m)


@lru_cache(maxsize=2)
def _process_camera(band: str, extent_m: float, step_m: float, cache_dir: Path, exposure_s: float,
                    star_magnitude: float, spot_snr: float) -> LowfsCamera:
    return LowfsCamera.create(band, extent_m, step_m, cache_dir, exposure_s, star_magnitude, spot_snr)


def shared_camera(config: ShearConfig) -> LowfsCamera:
    """The camera of `config`, made once per process (a Monte Carlo worker loads or builds its
    ~90 MB library once for all its runs). Nothing in a camera changes after it is made, so
    sharing it changes no run; `library_built` is True only for the first caller when the
    library had to be built."""
    misses = _process_camera.cache_info().misses
    camera = _process_camera(config.band, config.library_extent_m, config.library_step_m, config.cache_dir,
                             config.exposure_s, config.star_magnitude, config.spot_snr)
    return camera if _process_camera.cache_info().misses > misses else replace(camera, library_built=False)


class ImageShearModel:
    """The image-matching shear model behind `ShearSensor` (`sensor_model: image`)."""

    def __init__(self, config: ShearConfig):
        self.camera = shared_camera(config)
        self._reject_sigma_3_m = config.reject_sigma_3_m

    def measure(self, true_xy: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray] | None:
        """Measured (x, y), m, and the matcher's covariance, m²; None when not trustworthy.

        A shadow beyond the rendered range falls outside the pupil's useful field: nothing to
        match.
        """
        if not self.camera.in_render_range(true_xy):
            return None
        m = self.camera.observe(true_xy, rng)
        if m is None or not trustworthy(m, self._reject_sigma_3_m):
            return None
        return m.xy, m.covariance
