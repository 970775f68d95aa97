#!/usr/bin/env python3
"""Monte Carlo performance of the LOWFS image-matching shear sensor (the milestone's table).

For red 10th, green 8th and blue 8th magnitude (1 s exposures) it images the starshade at random
offsets on rings of radius 0 … `--max-radius` m, matches each noisy image and reports per radius the
3σ error per axis (3 × RMS over trials and both axes, rare gross mismatches included), a robust
3σ of the core (3 × 1.4826 × median absolute error per axis, insensitive to those mismatches) and
the fraction of samples the sensor refused. Printed and saved to --out (default runs/lowfs):
- `lowfs_table.txt`/`.json`: band, magnitude, median over radii ≤ 1 m (the control region) of the
  3σ error, and the analytic 3σ = 3·FWHM/(c·SNR) (`starshade_sensing.lowfs.photometry`);
- `lowfs_error_vs_offset.png`: 3σ error versus lateral offset for the three bands.
`--curve PATH` also writes the blue-band robust curve (the conservative model is Gaussian, so it
takes the core's σ; one mismatch in hundreds would otherwise make the curve jump between radii)
in the format of the conservative model's data file
(src/starshade_sensing/data/conservative_curve.json), recording the command that made it.

Example: scripts/lowfs_performance.py --trials 400 --curve src/starshade_sensing/data/conservative_curve.json
"""
import sys

import _bootstrap

_bootstrap.ensure_venv()

import argparse  # noqa: E402
import json  # noqa: E402
import shlex  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from starshade_sensing.config import resolve_cache_dir  # noqa: E402
from starshade_sensing.lowfs import photometry  # noqa: E402
from starshade_sensing.lowfs.performance import analytic_sigma_3_m, error_vs_radius  # noqa: E402
from starshade_sensing.lowfs.sensor import LowfsCamera  # noqa: E402

CASES = (('red', 10.0, 1.6), ('green', 8.0, 3.6), ('blue', 8.0, 9.7))   # band, mag, milestone cm
CONTROL_RADIUS_M = 1.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--out', default='runs/lowfs', help='output directory (default runs/lowfs)')
    ap.add_argument('--trials', type=int, default=200, help='images per radius (default 200)')
    ap.add_argument('--radius-step', type=float, default=0.1, help='radius step, m (default 0.1)')
    ap.add_argument('--max-radius', type=float, default=2.0, help='largest radius, m (default 2.0)')
    ap.add_argument('--extent', type=float, default=2.2, help='library half-width, m (default 2.2)')
    ap.add_argument('--step', type=float, default=0.02, help='library grid step, m (default 0.02)')
    ap.add_argument('--reject-sigma-3', type=float, default=1.0,
                    help='refuse samples whose own 3σ estimate exceeds this, m (default 1.0, as the sensor)')
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--bands', default='red,green,blue', help='comma-separated subset of red,green,blue')
    ap.add_argument('--cache-dir', default='', help='library cache (default $STARSHADE_CACHE_DIR or ~/.cache/starshade/lowfs)')
    ap.add_argument('--curve', default='', help='also write the blue 8th-mag curve (conservative model data) here')
    ap.add_argument('--no-plot', action='store_true')
    args = ap.parse_args()
    if args.max_radius > args.extent - 0.1:
        ap.error('--max-radius must stay 0.1 m inside --extent (the library border refuses matches)')

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cache = resolve_cache_dir(args.cache_dir)
    rng = np.random.default_rng(args.seed)
    radii = np.round(np.arange(0.0, args.max_radius + 1e-9, args.radius_step), 6)
    bands = args.bands.split(',')
    rows, curves = [], {}
    for band, mag, milestone_cm in CASES:
        if band not in bands:
            continue
        t0 = time.perf_counter()
        cam = LowfsCamera.create(band, args.extent, args.step, cache, 1.0, mag, 0.0)
        t_lib = time.perf_counter() - t0
        sigma3, robust3, refused, t_match = error_vs_radius(cam, radii, args.trials, rng, args.reject_sigma_3)
        inside = radii <= CONTROL_RADIUS_M + 1e-9
        row = dict(band=band, magnitude=mag, median_3sigma_cm=100.0 * float(np.nanmedian(sigma3[inside])),
                   median_robust_3sigma_cm=100.0 * float(np.nanmedian(robust3[inside])),
                   analytic_3sigma_cm=100.0 * analytic_sigma_3_m(cam), milestone_3sigma_cm=milestone_cm,
                   spot_peak_e=cam.peak_e, spot_fwhm_m=cam.renderer.fwhm_m,
                   hypergaussian_spot_intensity=cam.renderer.peak_intensity,
                   assumed_spot_contrast=photometry.SPOT_PEAK_CONTRAST[band],
                   refused_fraction=float(refused[inside].mean()),
                   library_s=t_lib, library_built=cam.library_built, library_mb=cam.library.nbytes / 1e6,
                   match_ms=1e3 * t_match)
        rows.append(row)
        curves[band] = (sigma3, robust3, refused)
        print(f"{band:5s} {mag:4.1f} mag: median 3σ {row['median_3sigma_cm']:.2f} cm "
              f"(analytic {row['analytic_3sigma_cm']:.2f}, milestone {milestone_cm}), peak {cam.peak_e:.1f} e⁻, "
              f"refused {100 * row['refused_fraction']:.1f} %, library {t_lib:.1f} s "
              f"({'built' if cam.library_built else 'cached'}, {row['library_mb']:.0f} MB), "
              f"match {row['match_ms']:.2f} ms", flush=True)
        del cam

    header = (f'LOWFS image sensor, {args.trials} trials per radius, radii 0–{CONTROL_RADIUS_M} m for the '
              f'median, 1 s exposure\n'
              f"{'band':6s}{'mag':>6s}{'median 3σ (cm)':>16s}{'robust (cm)':>13s}{'analytic 3σ (cm)':>18s}{'milestone (cm)':>16s}"
              f"{'peak e⁻':>9s}{'refused':>9s}")
    lines = [header] + [f"{r['band']:6s}{r['magnitude']:6.1f}{r['median_3sigma_cm']:16.2f}{r['median_robust_3sigma_cm']:13.2f}"
                        f"{r['analytic_3sigma_cm']:18.2f}{r['milestone_3sigma_cm']:16.1f}{r['spot_peak_e']:9.1f}"
                        f"{100 * r['refused_fraction']:8.1f}%" for r in rows]
    table = '\n'.join(lines)
    print(table)
    (out / 'lowfs_table.txt').write_text(table + '\n')
    (out / 'lowfs_table.json').write_text(json.dumps(
        {'rows': rows, 'radius_m': radii.tolist(),
         'sigma_3_m': {b: c[0].tolist() for b, c in curves.items()},
         'robust_sigma_3_m': {b: c[1].tolist() for b, c in curves.items()},
         'refused_fraction': {b: c[2].tolist() for b, c in curves.items()}}, indent=1))

    if not args.no_plot:
        import matplotlib
        matplotlib.use('Agg')
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for (band, mag, _), color in zip([c for c in CASES if c[0] in curves], ('tab:red', 'tab:green', 'tab:blue')):
            ax.plot(radii, 100 * curves[band][0], 'o-', color=color, label=f'{band}, {mag:.0f} mag (RMS)')
            ax.plot(radii, 100 * curves[band][1], '--', color=color, label=f'{band}, robust')
        ax.axvline(1.2, color='k', ls=':', lw=0.8, label='pupil edge (1.2 m)')
        ax.set_xlabel('lateral offset (m)')
        ax.set_ylabel('3σ error per axis (cm)')
        ax.set_title('LOWFS image-matching sensor')
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / 'lowfs_error_vs_offset.png', dpi=120)
        print(f'saved {out}/lowfs_table.txt, lowfs_table.json, lowfs_error_vs_offset.png')

    if args.curve:
        if 'blue' not in curves:
            ap.error('--curve needs the blue band')
        sigma3 = curves['blue'][1]
        if np.any(np.isnan(sigma3)):
            ap.error('a radius had no delivered sample; cannot write the curve')
        data = {'description': 'LOWFS image sensor, blue band, 8th magnitude, 1 s: robust 3σ error per '
                               'axis (3 x 1.4826 x median absolute error, m) versus radial offset (m), unscaled; the conservative shear model '
                               'scales it so that its minimum is conservative.best_sigma_3_m',
                'command': 'scripts/lowfs_performance.py ' + ' '.join(shlex.quote(a) for a in sys.argv[1:]),
                'trials_per_radius': args.trials, 'library_extent_m': args.extent, 'library_step_m': args.step,
                'radius_m': radii.tolist(), 'sigma_3_m': [round(float(v), 5) for v in sigma3]}
        Path(args.curve).write_text(json.dumps(data, indent=1) + '\n')
        print(f'saved {args.curve}')


if __name__ == '__main__':
    main()
