#!/usr/bin/env python3
"""Design the optimised occulter of each science band and write the package data.

For blue, green and red (`starshade_sensing.lowfs.bands`) it solves the linear programs of
`starshade_sensing.lowfs.occulter.design` (largest inner disk by bisection, widest petals there;
a few minutes per band), checks every profile on a grid twice as fine in radius and wavelength
as the constraints (Fresnel–Hankel) and at off-grid points with the direct two-dimensional
Fresnel integral, and writes src/starshade_sensing/lowfs/occulter_profiles.json (the key of
every design's inputs, the profile, the check results) and, under --plots, one PNG per band:
the profile, its shadow in and out of the band, and the on-axis intensity versus wavelength.

Exit code 0 when every profile meets its intensity bound in both checks, 1 otherwise (the file
is still written, with the failing numbers in it).

Example: nice -n 10 python3 scripts/make_occulter_profiles.py --plots runs/occulter
"""
import sys

import _bootstrap

_bootstrap.ensure_venv()

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from starshade_sensing.lowfs import occulter, optics
from starshade_sensing.lowfs.bands import BANDS, BandGeometry

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_OUT = ROOT / 'src' / 'starshade_sensing' / 'lowfs' / occulter.PROFILES_RESOURCE


def check(design: occulter.Design) -> dict[str, Any]:
    """Largest in-band intensity on the fine Hankel grid and at off-grid direct-integral points."""
    spec = design.spec
    fine_rho = np.linspace(0.0, spec.shadow_radius_m, 2 * (spec.constraint_rho_m().size - 1) + 1)
    fine_lam = np.linspace(spec.band_min_m, spec.band_max_m, 2 * spec.n_wavelengths - 1)
    # direct check between the constraint points: half a step off in ρ and λ
    off_rho = spec.constraint_rho_m()[:-1] + 0.5 * spec.rho_step_m
    lam_step = (spec.band_max_m - spec.band_min_m) / (spec.n_wavelengths - 1)
    off_lam = spec.design_wavelengths_m()[:-1:4] + 0.5 * lam_step
    return {
        'max_in_band_intensity_hankel_fine': occulter.max_intensity(
            design.profile, fine_lam, fine_rho, spec.distance_m),
        'max_in_band_intensity_direct_offgrid': occulter.max_intensity(
            design.profile, off_lam, off_rho[::3], spec.distance_m, direct=True),
    }


def plot(band: BandGeometry, design: occulter.Design, path: Path) -> None:
    """Profile, shadows in and out of band, and on-axis intensity versus wavelength."""
    from matplotlib.figure import Figure

    prof = design.profile
    fig = Figure(figsize=(13, 4))
    ax1, ax2, ax3 = fig.subplots(1, 3)
    r = np.linspace(0.0, prof.tip_radius_m * 1.02, 2000)
    ax1.plot(r, prof(r), color='k')
    ax1.set_xlabel('radius r (m)')
    ax1.set_ylabel('A(r), opaque fraction')
    ax1.set_title(f'{band.name}: a = {prof.inner_radius_m:.2f} m, R = {prof.tip_radius_m:.2f} m')
    ax1.grid(alpha=0.3)
    rho = np.linspace(0.0, 3.0, 301)
    lo, hi = band.sensing_band_m
    for lam, style in ((band.band_min_m, 'b-'), (0.5 * (band.band_min_m + band.band_max_m), 'g-'),
                       (band.band_max_m, 'r-'), (0.5 * (lo + hi), 'm--'), (hi, 'k--')):
        inten = np.abs(prof.field(rho, lam, band.distance_m)) ** 2
        ax2.semilogy(rho, np.maximum(inten, 1e-16), style, label=f'{lam * 1e9:.0f} nm')
    ax2.axvline(design.spec.shadow_radius_m, color='k', lw=0.8, ls=':')
    ax2.axhline(design.spec.max_intensity, color='k', lw=0.8, ls=':')
    ax2.set_xlabel('distance from the shadow centre ρ (m)')
    ax2.set_ylabel('intensity (unobstructed = 1)')
    ax2.set_title('shadow in band (solid) and in the sensing band (dashed)')
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    lams = np.linspace(0.8 * band.band_min_m, hi + 100e-9, 300)
    on_axis = [float(np.abs(prof.field(np.array([0.0]), lam, band.distance_m)[0]) ** 2) for lam in lams]
    ax3.semilogy(lams * 1e9, np.maximum(on_axis, 1e-16), 'k-')
    ax3.axvspan(band.band_min_m * 1e9, band.band_max_m * 1e9, color='tab:blue', alpha=0.15, label='design band')
    ax3.axvspan(lo * 1e9, hi * 1e9, color='tab:red', alpha=0.15, label='LOWFS sensing band')
    ax3.set_xlabel('wavelength (nm)')
    ax3.set_ylabel('on-axis intensity')
    ax3.legend(fontsize=8)
    ax3.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def study(band: BandGeometry) -> list[dict[str, Any]]:
    """Sensing-band spot contrast of design variants of one band (a sensitivity study).

    Variants: the shipped design; the inner disk fixed at 0.3 R and 0.4 R (widest petals there,
    i.e. designs away from the feasibility limit); the largest inner disk for a dark disk of
    1.4 m instead of 2.2 m; the largest inner disk for 1e-9 instead of 1e-10.
    """
    base = occulter.DesignSpec.for_band(band)
    variants: list[tuple[str, occulter.Profile]] = [('shipped design', occulter.load_profile(band.name))]
    for frac in (0.3, 0.4):
        p = occulter.solve_at(base, frac * base.tip_radius_m)
        if p is not None:
            variants.append((f'inner disk fixed at {frac} R', p))
    for label, spec in (('dark disk 1.4 m', dataclasses.replace(base, shadow_radius_m=1.4)),
                        ('bound 1e-9', dataclasses.replace(base, max_intensity=1e-9))):
        variants.append((label, occulter.design(spec).profile))
    rows = []
    for label, p in variants:
        rows.append({'variant': label, 'inner_radius_m': p.inner_radius_m,
                     'sensing_spot_contrast': float(optics.intensity_profile(band, np.array([0.0]), None, p)[0])})
        print(f'{band.name}: {label}: a = {p.inner_radius_m:.2f} m, sensing spot contrast '
              f'{rows[-1]["sensing_spot_contrast"]:.3g}', flush=True)
    return rows


def main() -> int:
    """Design, check, write; exit code as in the module docstring."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--out', default=str(DEFAULT_OUT), help='profiles file (default: the package data)')
    ap.add_argument('--plots', default='', help='directory for the PNG plots (none if empty)')
    ap.add_argument('--bands', default='blue,green,red', help='comma-separated subset of blue,green,red')
    ap.add_argument('--study', default='',
                    help='instead of designing: write the design-variant sensitivity study to this JSON file')
    args = ap.parse_args()
    names = args.bands.split(',')
    unknown = [n for n in names if n not in BANDS]
    if unknown:
        ap.error(f'unknown band(s): {", ".join(unknown)}')
    if args.study:
        result = {name: study(BANDS[name]) for name in names}
        Path(args.study).write_text(json.dumps(result, indent=1, allow_nan=False) + '\n')
        print(f'saved {args.study}')
        return 0
    designs: dict[str, occulter.Design] = {}
    extra: dict[str, dict[str, Any]] = {}
    ok = True
    for name in names:
        t0 = time.perf_counter()
        d = occulter.design(occulter.DesignSpec.for_band(BANDS[name]))
        facts = check(d)
        facts['design_s'] = round(time.perf_counter() - t0, 1)
        worst = max(facts['max_in_band_intensity_hankel_fine'], facts['max_in_band_intensity_direct_offgrid'])
        facts['meets_bound'] = bool(worst <= d.spec.max_intensity)
        ok &= facts['meets_bound']
        designs[name], extra[name] = d, facts
        print(f'{name}: inner disk {d.profile.inner_radius_m:.3f} m (infeasible at '
              f'{d.infeasible_inner_radius_m:.3f}), tip {d.profile.tip_radius_m:.3f} m, max in-band '
              f'intensity {facts["max_in_band_intensity_hankel_fine"]:.3g} (fine Hankel), '
              f'{facts["max_in_band_intensity_direct_offgrid"]:.3g} (direct), {facts["design_s"]} s',
              flush=True)
        if args.plots:
            Path(args.plots).mkdir(parents=True, exist_ok=True)
            plot(BANDS[name], d, Path(args.plots) / f'occulter_{name}.png')
    Path(args.out).write_text(occulter.profiles_to_json(designs, extra))
    print(f'saved {args.out}')
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
