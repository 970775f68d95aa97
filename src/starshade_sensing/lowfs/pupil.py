"""LOWFS pupil camera geometry: which sub-pixel samples of the 32×32 pupil image see light.

The pupil image maps the 2.4 m telescope aperture onto 32×32 pixels (7.5 cm per pixel in the
pupil plane). The aperture has a central obscuration (0.32 D, which hides the central spot at
zero offset, docs/design.md section 5) and thin spider struts. Each pixel integrates the shadow
intensity over its area; we sample it on a `subsample`×`subsample` grid of sub-pixel centres, and
only the open sub-pixels (inside the aperture, outside obscuration and struts) are kept.
Pupil coordinates are the lateral x, y of frame F, metres, origin on the telescope axis.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class PupilGeometry:
    """The pupil camera: aperture, pixels, obscuration, struts, sub-pixel sampling."""

    diameter_m: float = 2.4
    n_pixels: int = 32
    obscuration_ratio: float = 0.32      # central obscuration diameter / aperture diameter
    n_struts: int = 6                    # radial spider struts, equally spaced in azimuth
    strut_width_m: float = 0.03
    strut_angle_deg: float = 90.0        # azimuth of the first strut, from +x
    subsample: int = 4

    @property
    def pixel_m(self) -> float:
        """Pupil-plane pixel size, m."""
        return self.diameter_m / self.n_pixels

    def as_dict(self) -> dict[str, float | int]:
        """Return the fields as a dict (for the library key)."""
        return asdict(self)


@dataclass(frozen=True)
class PupilSampling:
    """Open sub-pixel samples grouped by pixel.

    `xy` (n_sub, 2) m: sub-pixel centres, sorted by pixel; `starts` (n_kept,) first sub-pixel of
    each kept pixel (for np.add.reduceat); `pixel_index` (n_kept,) flat index of each kept pixel
    in the 32×32 image (a pixel is kept when any of its sub-pixels is open).
    """

    geometry: PupilGeometry
    xy: np.ndarray
    starts: np.ndarray
    pixel_index: np.ndarray

    @property
    def n_pixels_kept(self) -> int:
        """Number of pixels with at least one open sub-pixel."""
        return self.pixel_index.size

    def integrate(self, sub_values: np.ndarray) -> np.ndarray:
        """Pixel values (..., n_kept) from intensities at the open sub-pixels (..., n_sub).

        The mean over the pixel's sub-pixel grid, masked ones counting as zero.
        """
        n2 = self.geometry.subsample ** 2
        return np.add.reduceat(sub_values, self.starts, axis=-1) / n2


def open_mask(geometry: PupilGeometry, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Return True where (x, y) (m) is inside the clear aperture."""
    r = np.hypot(x, y)
    inside = (r <= 0.5 * geometry.diameter_m) & (r >= 0.5 * geometry.obscuration_ratio * geometry.diameter_m)
    for k in range(geometry.n_struts):
        phi = np.deg2rad(geometry.strut_angle_deg) + 2.0 * np.pi * k / geometry.n_struts
        ux, uy = np.cos(phi), np.sin(phi)
        along = x * ux + y * uy
        across = -x * uy + y * ux
        inside &= ~((along > 0.0) & (np.abs(across) < 0.5 * geometry.strut_width_m))
    mask: np.ndarray = inside
    return mask


def sample_pupil(geometry: PupilGeometry) -> PupilSampling:
    """Open sub-pixel samples of `geometry`, grouped by pixel."""
    n, s, pix = geometry.n_pixels, geometry.subsample, geometry.pixel_m
    centres = (np.arange(n) - 0.5 * (n - 1)) * pix
    offsets = (np.arange(s) - 0.5 * (s - 1)) * (pix / s)
    # sub-pixel grid ordered pixel by pixel: (row, col, sub_row, sub_col)
    yy = centres[:, None, None, None] + offsets[None, None, :, None]
    xx = centres[None, :, None, None] + offsets[None, None, None, :]
    yy, xx = np.broadcast_arrays(yy, xx)
    xs, ys = xx.reshape(-1), yy.reshape(-1)
    pixel_of = np.repeat(np.arange(n * n), s * s)
    keep = open_mask(geometry, xs, ys)
    xs, ys, pixel_of = xs[keep], ys[keep], pixel_of[keep]
    pixel_index, starts = np.unique(pixel_of, return_index=True)
    return PupilSampling(geometry, np.stack([xs, ys], axis=1), starts, pixel_index)
