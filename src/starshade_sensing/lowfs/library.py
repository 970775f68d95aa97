"""Noiseless LOWFS pupil images: rendering at any offset, and the matching library on a grid.

Image model: a starshade at lateral offset s = (x, y) in F casts its shadow centred at s on the
pupil, so the intensity at pupil point p is I(|p − s|) with I the radial profile of
`optics.intensity_profile` (the optimised occulter's shadow in the sensing band). Images here
are in units of the central spot's peak intensity (a fully open pixel at the spot centre = 1);
photometry scales them to electrons.

The radial profile is tabulated once against q = ρ² on a uniform grid, so that rendering needs no
square root: q = (px − x)² + (py − y)² indexes the table directly (nearest entry; with 2²⁰ entries
the spacing is ~1e-5 m², a relative intensity error ~1e-5, far below the photon noise).

The library (grid of offsets ±extent at `step`) is built once per configuration and cached on disk
under a key that hashes every parameter shaping it (band geometry, the occulter profile's
digest, the sensing wavelengths and their electron weights, pupil, grid, format version); a
changed parameter gives a new key, hence a rebuild.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from . import occulter, optics
from ._types import FloatArray
from .pupil import PupilGeometry, PupilSampling, sample_pupil

FORMAT_VERSION = 3
_PROFILE_STEP_M = 1e-3      # tabulation step of the shadow profile, m
_FIELD_STEP_M = 4e-3        # step at which the Fresnel integrals are evaluated, m
_Q_TABLE_SIZE = 1 << 20
COARSE_STRIDE = 2           # matcher's global search uses every 2nd grid point per axis


@dataclass(frozen=True)
class LibrarySpec:
    """Everything that shapes a library."""

    band: str
    extent_m: float = 1.5
    step_m: float = 0.02
    pupil: PupilGeometry = field(default_factory=PupilGeometry)

    @property
    def n_side(self) -> int:
        """Grid points per axis."""
        return 2 * int(round(self.extent_m / self.step_m)) + 1

    def grid(self) -> np.ndarray:
        """Offsets along one axis, m (the library covers grid × grid)."""
        half = (self.n_side - 1) // 2
        return np.arange(-half, half + 1) * self.step_m

    def key(self) -> str:
        """Hash of everything that shapes the library, hex."""
        band = optics.BANDS[self.band]
        shaping = {
            'format': FORMAT_VERSION,
            'band': asdict(band),
            'occulter': occulter.load_profile(self.band).digest(),
            'optics': {'wavelengths_m': band.sensing_wavelengths_m().tolist(),
                       'weights': [round(float(w), 12) for w in optics.sensing_weights(band)],
                       'nodes_per_cell': optics.SENSING_NODES_PER_CELL,
                       'profile_step_m': _PROFILE_STEP_M, 'field_step_m': _FIELD_STEP_M,
                       'q_table': _Q_TABLE_SIZE},
            'pupil': self.pupil.as_dict(),
            'extent_m': self.extent_m, 'step_m': self.step_m,
        }
        return hashlib.sha256(json.dumps(shaping, sort_keys=True).encode()).hexdigest()[:20]


@lru_cache(maxsize=8)
def tabulated_profile(band: str, n_rho: int) -> FloatArray:
    """`optics.intensity_profile` at ρ = 0, 1 mm, … (n_rho points), cached per process.

    The Fresnel integrals are evaluated every `_FIELD_STEP_M` and interpolated by a cubic spline
    (the profile varies on scales of 0.1 m and more: relative error < 1e-5, checked by a test),
    4× fewer integrals than evaluating every table point.
    """
    rho_max = (n_rho - 1) * _PROFILE_STEP_M
    coarse = np.arange(int(np.ceil(rho_max / _FIELD_STEP_M)) + 1, dtype=np.float64) * _FIELD_STEP_M
    values = optics.intensity_profile(optics.BANDS[band], coarse)
    table: FloatArray = CubicSpline(coarse, values)(np.arange(n_rho) * _PROFILE_STEP_M)
    return table


class Renderer:
    """Noiseless pixel images (spot-peak units) of the kept pupil pixels for any offsets."""

    def __init__(self, band: str, pupil: PupilGeometry, max_offset_m: float):
        self.band = optics.BANDS[band]
        self.sampling: PupilSampling = sample_pupil(pupil)
        rho_max = 0.5 * pupil.diameter_m * np.sqrt(2.0) + max_offset_m * np.sqrt(2.0) + 0.05
        n_rho = int(np.ceil(rho_max / _PROFILE_STEP_M)) + 1
        rho = np.arange(n_rho) * _PROFILE_STEP_M
        profile = tabulated_profile(band, n_rho)
        #: sensed spot peak intensity relative to the unobstructed star (photometry scales by it)
        self.peak_intensity = float(profile[0])
        self.fwhm_m = optics.spot_fwhm_m(band)
        self._q_max = rho[-1] ** 2
        q = np.linspace(0.0, self._q_max, _Q_TABLE_SIZE)
        self._table = np.interp(np.sqrt(q), rho, profile / profile[0]).astype(np.float32)
        self._q_scale = np.float32((_Q_TABLE_SIZE - 1) / self._q_max)
        self._x = self.sampling.xy[:, 0].astype(np.float32)
        self._y = self.sampling.xy[:, 1].astype(np.float32)

    def render(self, offsets_xy: np.ndarray) -> np.ndarray:
        """(n, n_kept) float32 images for (n, 2) offsets, m."""
        off = np.asarray(offsets_xy, np.float32).reshape(-1, 2)
        dx = self._x[None, :] - off[:, :1]
        dy = self._y[None, :] - off[:, 1:]
        q = dx * dx + dy * dy
        idx = (q * self._q_scale + np.float32(0.5)).astype(np.int32)
        if idx.max() >= _Q_TABLE_SIZE:
            raise ValueError('offset beyond the tabulated shadow profile')
        return self.sampling.integrate(self._table[idx])


@dataclass
class Library:
    """Equalised library images and what matching needs.

    `images` (n_side², n_kept) float32: noiseless images divided by their mean, row-major over
    (y index, x index) of `grid`; `half_norm2` (n_side²,) float32: ½|image|²; `mean` (n_side²,)
    float32: mean pixel value before equalisation (spot-peak units).
    """

    spec: LibrarySpec
    grid: np.ndarray
    images: np.ndarray
    half_norm2: np.ndarray
    mean: np.ndarray

    def __post_init__(self) -> None:
        """Build the matcher's coarse sub-grid."""
        # the coarse sub-grid of the matcher's global search (every COARSE_STRIDE-th point per
        # axis, centre included) as a contiguous copy: +1/COARSE_STRIDE² memory
        n = self.grid.size
        centre = (n - 1) // 2
        axis = np.concatenate([np.arange(centre, -1, -COARSE_STRIDE)[::-1],
                               np.arange(centre + COARSE_STRIDE, n, COARSE_STRIDE)])
        self.coarse_iy, self.coarse_ix = (a.ravel() for a in np.meshgrid(axis, axis, indexing='ij'))
        self.coarse_rows = self.coarse_iy * n + self.coarse_ix
        self.coarse_images = np.ascontiguousarray(self.images[self.coarse_rows])

    @property
    def nbytes(self) -> int:
        """Memory of the arrays, bytes."""
        return sum(a.nbytes for a in (self.images, self.coarse_images, self.half_norm2, self.mean))


def build_library(spec: LibrarySpec, renderer: Renderer) -> Library:
    """Render and equalise every grid image of `spec`."""
    grid = spec.grid()
    n = grid.size
    images = np.empty((n * n, renderer.sampling.n_pixels_kept), np.float32)
    for row, y in enumerate(grid):          # one grid row at a time bounds the temporaries (~10 MB)
        offsets = np.stack([grid, np.full(n, y)], axis=1)
        images[row * n:(row + 1) * n] = renderer.render(offsets)
    mean = images.mean(axis=1)
    images /= mean[:, None]
    half_norm2 = 0.5 * np.einsum('ij,ij->i', images, images)
    return Library(spec, grid, images, half_norm2.astype(np.float32), mean.astype(np.float32))


def load_or_build(spec: LibrarySpec, renderer: Renderer, cache_dir: Path) -> tuple[Library, bool]:
    """Load the library for `spec` from `cache_dir`, or build and save it.

    Loaded when a file with the same key is present. Returns (library, built).
    """
    key = spec.key()
    path = Path(cache_dir) / f'lowfs_{spec.band}_{key}.npz'
    if path.is_file():
        with np.load(path) as data:
            if str(data['key']) == key:
                return Library(spec, data['grid'], data['images'], data['half_norm2'], data['mean']), False
    lib = build_library(spec, renderer)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f'{path.stem}.{os.getpid()}.tmp.npz')   # atomic: parallel runs share the cache
    np.savez(tmp, key=key, grid=lib.grid, images=lib.images, half_norm2=lib.half_norm2, mean=lib.mean)
    os.replace(tmp, path)
    return lib, True
