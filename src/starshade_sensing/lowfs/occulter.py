"""Optimised starshade occulter per science band (docs/lowfs.md, section 2).

The radial apodization profile by linear programming, its Fresnel–Hankel shadow, an
independent direct Fresnel integral, and the cached profiles shipped with the package.

Profile. A(r) is the azimuthal average of the petals (the fraction of the circle of radius r
that is opaque): A = 1 on the inner disk r < a, piecewise linear between nodes equally spaced
from a to the tip radius R = θ_IWA·z (node values free), A = 0 beyond R. Constraints, with
N = `DesignSpec.n_petals` petals:
- 0 ≤ A ≤ 1 and non-increasing in r;
- petal width A·2πr/N ≥ `tip_width_m` up to the tip (the petals end in a finite tip at R);
- gap between petals (1 − A)·2πr/N ≥ `min_gap_m` beyond the inner disk.
Field at lateral distance ρ behind the occulter (Fresnel; the opaque part subtracted from the
unobstructed unit plane wave):
    U(ρ) = 1 − (2π/(iλz)) e^{iπρ²/(λz)} ∫₀^R A(r) J₀(2πrρ/(λz)) e^{iπr²/(λz)} r dr,
which is affine in the node values: U = u₀ + G·A (`field_terms`). Intensity = |U|² (1 = no
starshade).

Linear program (the approach of Vanderbei, Spergel & Kasdin 2007, ApJ 665, 794): for a given
inner disk radius a, |Re U| ≤ s and |Im U| ≤ s with s = √(I_max/2) (so |U|² ≤ I_max) at every
ρ on a grid over the shadow disk (telescope radius 1.2 m + 1 m margin) and every wavelength on a
grid over the design band. Objective: the largest inner disk a for which the program is
feasible (bisection over a; the occulter's size R is fixed by the inner working angle, so the
largest inner disk is the shortest petals, i.e. the least apodization the band allows), and at
that a the largest opaque area ∫A 2πr dr (the widest petals). Solved with HiGHS
(`scipy.optimize.linprog`).

Independent check (`direct_field`): the two-dimensional Fresnel integral evaluated directly, the
azimuth by the trapezoidal rule (spectrally exact for the periodic integrand) instead of the
Bessel function, on a different radial quadrature.

The profiles are computed by scripts/make_occulter_profiles.py and stored in
`occulter_profiles.json` (this package) under the hash of every input of the design
(`DesignSpec.key`); `load_profile` refuses a stale file.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from functools import cache
from importlib import resources
from typing import Any

import numpy as np
import scipy
from scipy.optimize import linprog
from scipy.sparse import coo_matrix, vstack
from scipy.special import j0

from ._types import ComplexArray, FloatArray
from .bands import BANDS, BandGeometry

#: Version of the design formulation; part of every key.
FORMAT_VERSION = 1
PROFILES_RESOURCE = 'occulter_profiles.json'
_DISK_PANEL_M = 0.5
_DISK_NODES = 16
_CHUNK = 1024


@dataclass(frozen=True)
class DesignSpec:
    """Every input of one occulter design.

    Parameters
    ----------
    band_min_m, band_max_m : float
        Design (science) band, m.
    distance_m : float
        Telescope–starshade distance z, m.
    tip_radius_m : float
        Petal tip radius R = θ_IWA·z, m.
    shadow_radius_m : float
        Radius of the dark disk at the telescope: the telescope radius 1.2 m + 1 m margin.
    max_intensity : float
        Largest allowed shadow intensity over that disk, at every design wavelength.
    n_petals : int
        Number of petals (24, as the SRP model of the environment).
    tip_width_m, min_gap_m : float
        Smallest petal width (at the tip) and smallest gap between petals (at the inner disk),
        m: 0.1 mm. In the azimuthal average a tip of width w is a step of N·w/(2πR) in A at R
        (2.5e-5 for 0.1 mm), whose edge wave (amplitude ≈ the step) the rest of the profile
        must cancel over the whole band; with 1 mm (a step of 2.5e-4) no profile with an inner
        disk ≥ 0.2 R reaches 1e-10, with 0.1 mm one does (docs/lowfs.md).
    node_step_m : float
        Spacing of the profile's nodes, m.
    rho_step_m : float
        Spacing of the constraint points over the shadow disk, m.
    n_wavelengths : int
        Constraint wavelengths, equally spaced over the design band, edges included.
    nodes_per_cell : int
        Gauss–Legendre nodes per profile cell in the field integral.
    inner_bounds : tuple of float
        Bisection interval of the inner disk radius, as fractions of the tip radius.
    bisection_steps : int
        Halvings of that interval (final resolution (0.95 − 0.2)·R/2⁹ ≈ 2 cm).
    """

    band_min_m: float
    band_max_m: float
    distance_m: float
    tip_radius_m: float
    shadow_radius_m: float = 2.2
    max_intensity: float = 1e-10
    n_petals: int = 24
    tip_width_m: float = 1e-4
    min_gap_m: float = 1e-4
    node_step_m: float = 0.02
    rho_step_m: float = 0.05
    n_wavelengths: int = 41
    nodes_per_cell: int = 4
    inner_bounds: tuple[float, float] = (0.2, 0.95)
    bisection_steps: int = 9

    @classmethod
    def for_band(cls, band: BandGeometry) -> DesignSpec:
        """Return the design of a science band with the default constraints."""
        return cls(band.band_min_m, band.band_max_m, band.distance_m, band.radius_m)

    def key(self) -> str:
        """Hash of every input (and of the formulation's version), hex."""
        shaping = {'format': FORMAT_VERSION, **asdict(self)}
        return hashlib.sha256(json.dumps(shaping, sort_keys=True).encode()).hexdigest()[:20]

    def design_wavelengths_m(self) -> FloatArray:
        """Constraint wavelengths, m."""
        return np.linspace(self.band_min_m, self.band_max_m, self.n_wavelengths)

    def constraint_rho_m(self) -> FloatArray:
        """Constraint points over the shadow disk, m (centre and edge included)."""
        n = int(np.ceil(self.shadow_radius_m / self.rho_step_m))
        return np.linspace(0.0, self.shadow_radius_m, n + 1)


@dataclass(frozen=True)
class Profile:
    """A radial apodization profile.

    1 inside `inner_radius_m`, linear between `values` at nodes equally spaced from
    `inner_radius_m` to `tip_radius_m`, 0 beyond.

    Parameters
    ----------
    inner_radius_m, tip_radius_m : float
        Inner disk radius a and tip radius R, m.
    values : ndarray
        A at the nodes (first node at a, last at R).
    """

    inner_radius_m: float
    tip_radius_m: float
    values: FloatArray

    @property
    def nodes_m(self) -> FloatArray:
        """Node radii, m."""
        return np.linspace(self.inner_radius_m, self.tip_radius_m, self.values.size)

    def __call__(self, r_m: FloatArray) -> FloatArray:
        """A(r) at radii `r_m`, m."""
        r = np.asarray(r_m, float)
        inside = np.interp(r, self.nodes_m, self.values)
        return np.where(r < self.inner_radius_m, 1.0, np.where(r > self.tip_radius_m, 0.0, inside))

    def field(self, rho_m: FloatArray, wavelength_m: float, distance_m: float,
              nodes_per_cell: int = 4) -> ComplexArray:
        """Complex field U(ρ) at the telescope (Fresnel–Hankel route), unobstructed = 1."""
        u0, g = field_terms(self.inner_radius_m, self.tip_radius_m, self.values.size,
                            np.asarray(rho_m, float), wavelength_m, distance_m, nodes_per_cell)
        return u0 + g @ self.values

    def digest(self) -> str:
        """Hash of the profile itself (radii and node values), hex."""
        h = hashlib.sha256(np.array([self.inner_radius_m, self.tip_radius_m]).tobytes())
        h.update(np.ascontiguousarray(self.values, np.float64).tobytes())
        return h.hexdigest()[:20]


def _gauss_on_cells(edges: FloatArray, n: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Gauss–Legendre nodes, weights and local coordinate t ∈ (0, 1) of `n` nodes per cell."""
    x, w = np.polynomial.legendre.leggauss(n)
    half = 0.5 * np.diff(edges)
    mid = 0.5 * (edges[1:] + edges[:-1])
    nodes = (mid[:, None] + half[:, None] * x[None, :]).ravel()
    weights = (half[:, None] * w[None, :]).ravel()
    t = np.broadcast_to(0.5 * (x + 1.0), (edges.size - 1, n)).ravel()
    return nodes, weights, t


def _disk_quadrature(inner_radius_m: float) -> tuple[FloatArray, FloatArray]:
    if inner_radius_m <= 0.0:
        return np.empty(0), np.empty(0)
    edges = np.linspace(0.0, inner_radius_m, int(np.ceil(inner_radius_m / _DISK_PANEL_M)) + 1)
    r, w, _ = _gauss_on_cells(edges, _DISK_NODES)
    return r, w


def field_terms(inner_radius_m: float, tip_radius_m: float, n_values: int, rho_m: FloatArray,
                wavelength_m: float, distance_m: float,
                nodes_per_cell: int = 4) -> tuple[ComplexArray, ComplexArray]:
    """Compute the field's affine dependence on the node values: U = u₀ + G·values.

    Parameters
    ----------
    inner_radius_m, tip_radius_m : float
        Inner disk radius and tip radius, m.
    n_values : int
        Number of profile nodes (equally spaced from the inner radius to the tip).
    rho_m : ndarray
        Lateral distances from the shadow's centre, m.
    wavelength_m, distance_m : float
        Wavelength and telescope–starshade distance, m.
    nodes_per_cell : int
        Gauss–Legendre nodes per profile cell.

    Returns
    -------
    u0 : ndarray of complex
        (n_rho,) field of the inner disk alone.
    g : ndarray of complex
        (n_rho, n_values) field per unit node value (piecewise-linear hat functions).
    """
    rho = np.asarray(rho_m, float).ravel()
    lz = wavelength_m * distance_m
    edges = np.linspace(inner_radius_m, tip_radius_m, n_values)
    r_cell, w_cell, t = _gauss_on_cells(edges, nodes_per_cell)
    cell = np.repeat(np.arange(n_values - 1), nodes_per_cell)
    r_disk, w_disk = _disk_quadrature(inner_radius_m)
    k_cell = w_cell * r_cell * np.exp(1j * np.pi * r_cell ** 2 / lz)
    k_disk = w_disk * r_disk * np.exp(1j * np.pi * r_disk ** 2 / lz)
    u0 = np.empty(rho.size, complex)
    g = np.zeros((rho.size, n_values), complex)
    for start in range(0, rho.size, _CHUNK):            # bounded memory
        part = slice(start, start + _CHUNK)
        pre = -(2.0 * np.pi / (1j * lz)) * np.exp(1j * np.pi * rho[part] ** 2 / lz)
        arg = 2.0 * np.pi * rho[part, None] / lz
        u0[part] = 1.0 + pre * (j0(arg * r_disk[None, :]) @ k_disk)
        per_node = j0(arg * r_cell[None, :]) * k_cell[None, :] * pre[:, None]
        # hat functions: a node value enters its left cell with weight t, its right with 1 − t
        g[part, :-1] += _sum_by_cell(per_node * (1.0 - t)[None, :], cell, n_values - 1)
        g[part, 1:] += _sum_by_cell(per_node * t[None, :], cell, n_values - 1)
    return u0, g


def _sum_by_cell(values: ComplexArray, cell: np.ndarray, n_cells: int) -> ComplexArray:
    starts = np.searchsorted(cell, np.arange(n_cells))
    return np.add.reduceat(values, starts, axis=1)


def direct_field(profile: Profile, rho_m: FloatArray, wavelength_m: float, distance_m: float,
                 n_azimuth: int = 64) -> ComplexArray:
    """Field U(ρ) by the direct two-dimensional Fresnel integral (the independent check).

    U(ρ) = 1 − (1/(iλz)) ∫∫ A(r) exp(iπ|r − ρ|²/(λz)) d²r, the azimuth summed by the trapezoidal
    rule on `n_azimuth` points (the integrand is periodic and entire, so the error is of the order
    of J_n(2πRρ/(λz)): below 1e-30 here), the radius on 12-node Gauss–Legendre panels of 0.25 m
    over the inner disk and 3 nodes per profile cell beyond (the Hankel route: Bessel J₀,
    16-node panels of 0.5 m and 4 nodes per cell).

    Parameters
    ----------
    profile : Profile
        The occulter.
    rho_m : ndarray
        Lateral distances, m.
    wavelength_m, distance_m : float
        Wavelength and distance, m.
    n_azimuth : int
        Trapezoidal points in azimuth.

    Returns
    -------
    ndarray of complex
        U at each ρ.
    """
    a = profile.inner_radius_m
    disk_edges = np.linspace(0.0, a, int(np.ceil(a / 0.25)) + 1)
    r_d, w_d, _ = _gauss_on_cells(disk_edges, 12)
    r_p, w_p, _ = _gauss_on_cells(profile.nodes_m, 3)
    r = np.concatenate([r_d, r_p])
    w = np.concatenate([w_d, w_p]) * profile(r) * r
    lz = wavelength_m * distance_m
    cos_phi = np.cos(2.0 * np.pi * np.arange(n_azimuth) / n_azimuth)
    rho = np.asarray(rho_m, float).ravel()
    out = np.empty(rho.size, complex)
    for i, p in enumerate(rho):
        phase = np.pi * (r[:, None] ** 2 + p * p - 2.0 * r[:, None] * p * cos_phi[None, :]) / lz
        integral = 2.0 * np.pi * np.mean(np.exp(1j * phase), axis=1) @ w
        out[i] = 1.0 - integral / (1j * lz)
    return out


def _node_bounds(spec: DesignSpec, nodes: FloatArray) -> tuple[FloatArray, FloatArray]:
    lower = spec.n_petals * spec.tip_width_m / (2.0 * np.pi * nodes)
    upper = 1.0 - spec.n_petals * spec.min_gap_m / (2.0 * np.pi * nodes)
    return lower, upper


def _n_values(spec: DesignSpec, inner_radius_m: float) -> int:
    return int(np.ceil((spec.tip_radius_m - inner_radius_m) / spec.node_step_m)) + 1


def solve_at(spec: DesignSpec, inner_radius_m: float) -> Profile | None:
    """Solve for the widest-petal profile with inner disk radius `inner_radius_m`.

    Returns None when no profile meets every constraint of `spec` (the linear program is
    infeasible).
    """
    n = _n_values(spec, inner_radius_m)
    rho = spec.constraint_rho_m()
    u0_parts, g_parts = [], []
    for lam in spec.design_wavelengths_m():
        u0, g = field_terms(inner_radius_m, spec.tip_radius_m, n, rho, float(lam), spec.distance_m,
                            spec.nodes_per_cell)
        u0_parts.append(u0)
        g_parts.append(g)
    u0_all = np.concatenate(u0_parts)
    g_all = np.concatenate(g_parts)
    s = np.sqrt(0.5 * spec.max_intensity)
    g_ri = np.concatenate([g_all.real, g_all.imag])
    u_ri = np.concatenate([u0_all.real, u0_all.imag])
    # s ≥ u₀ + G·x ≥ −s for the real and imaginary parts; x_{j+1} − x_j ≤ 0 (non-increasing)
    monotone = coo_matrix((np.concatenate([np.ones(n - 1), -np.ones(n - 1)]),
                           (np.concatenate([np.arange(n - 1)] * 2),
                            np.concatenate([np.arange(1, n), np.arange(n - 1)]))), shape=(n - 1, n))
    a_ub = vstack([coo_matrix(g_ri), coo_matrix(-g_ri), monotone]).tocsr()
    b_ub = np.concatenate([s - u_ri, s + u_ri, np.zeros(n - 1)])
    nodes = np.linspace(inner_radius_m, spec.tip_radius_m, n)
    lower, upper = _node_bounds(spec, nodes)
    area = _hat_area(nodes)
    res = linprog(-area, A_ub=a_ub, b_ub=b_ub, bounds=np.stack([lower, upper], axis=1),
                  method='highs')
    if res.status != 0:
        return None
    values = np.clip(np.asarray(res.x, float), lower, upper)
    return Profile(float(inner_radius_m), spec.tip_radius_m, values)


def _hat_area(nodes: FloatArray) -> FloatArray:
    """∫ hat_j(r) 2πr dr for piecewise-linear hat functions on `nodes` (exact)."""
    h = np.diff(nodes)
    left = 2.0 * np.pi * h * (nodes[:-1] / 3.0 + nodes[1:] / 6.0)     # weight of the left node
    right = 2.0 * np.pi * h * (nodes[:-1] / 6.0 + nodes[1:] / 3.0)
    area = np.zeros(nodes.size)
    area[:-1] += left
    area[1:] += right
    return area


@dataclass(frozen=True)
class Design:
    """Result of `design`: the profile and the bisection's record.

    Parameters
    ----------
    spec : DesignSpec
        The inputs.
    profile : Profile
        The profile at the largest feasible inner disk.
    infeasible_inner_radius_m : float
        The smallest inner radius found infeasible (the true limit lies between).
    """

    spec: DesignSpec
    profile: Profile
    infeasible_inner_radius_m: float


def design(spec: DesignSpec) -> Design:
    """Largest feasible inner disk by bisection, then the widest-petal profile there.

    Raises
    ------
    RuntimeError
        When even the smallest inner disk of the interval is infeasible.
    """
    lo = spec.inner_bounds[0] * spec.tip_radius_m
    hi = spec.inner_bounds[1] * spec.tip_radius_m
    best = solve_at(spec, lo)
    if best is None:
        raise RuntimeError(f'no feasible occulter with an inner disk of {lo:.2f} m')
    if solve_at(spec, hi) is not None:
        raise RuntimeError(f'the bisection interval is too small: {hi:.2f} m is feasible')
    for _ in range(spec.bisection_steps):
        mid = 0.5 * (lo + hi)
        trial = solve_at(spec, mid)
        if trial is None:
            hi = mid
        else:
            lo, best = mid, trial
    return Design(spec, best, hi)


def max_intensity(profile: Profile, wavelengths_m: FloatArray, rho_m: FloatArray,
                  distance_m: float, direct: bool = False) -> float:
    """Largest |U|² over the given wavelengths and distances (Hankel route, or `direct_field`)."""
    worst = 0.0
    for lam in np.asarray(wavelengths_m, float):
        u = (direct_field(profile, rho_m, float(lam), distance_m) if direct
             else profile.field(rho_m, float(lam), distance_m))
        worst = max(worst, float(np.max(np.abs(u) ** 2)))
    return worst


def profiles_to_json(designs: dict[str, Design], extra: dict[str, dict[str, Any]]) -> str:
    """Serialise `designs` (per band) and `extra` facts per band as the package-data file."""
    out: dict[str, Any] = {'format': FORMAT_VERSION, 'scipy': scipy.__version__, 'bands': {}}
    for name, d in designs.items():
        out['bands'][name] = {
            'key': d.spec.key(), 'spec': asdict(d.spec),
            'inner_radius_m': d.profile.inner_radius_m, 'tip_radius_m': d.profile.tip_radius_m,
            'infeasible_inner_radius_m': d.infeasible_inner_radius_m,
            'values': [float(v) for v in d.profile.values], 'digest': d.profile.digest(),
            **extra.get(name, {})}
    return json.dumps(out, indent=1) + '\n'


@cache
def _shipped() -> dict[str, Any]:
    text = resources.files('starshade_sensing.lowfs').joinpath(PROFILES_RESOURCE).read_text()
    data: dict[str, Any] = json.loads(text)
    return data


def shipped_record(band: str) -> dict[str, Any]:
    """Return the stored design record of a band (as written by `profiles_to_json`)."""
    record: dict[str, Any] = _shipped()['bands'][band]
    return record


def load_profile(band: str) -> Profile:
    """Load the shipped optimised profile of a science band.

    Raises
    ------
    ValueError
        When the stored design's inputs differ from the current `DesignSpec` of the band (the
        file is stale: rerun scripts/make_occulter_profiles.py).
    """
    record = shipped_record(band)
    expected = DesignSpec.for_band(BANDS[band]).key()
    if record['key'] != expected:
        raise ValueError(f'{PROFILES_RESOURCE}: the {band} design is stale (key {record["key"]}, '
                         f'expected {expected}); rerun scripts/make_occulter_profiles.py')
    return Profile(float(record['inner_radius_m']), float(record['tip_radius_m']),
                   np.asarray(record['values'], float))
