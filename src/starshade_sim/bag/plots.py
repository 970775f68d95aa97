"""PNG figures of one run, from `analysis.RunData` and its report.

Uses matplotlib's object API (`Figure` + Agg canvas), never pyplot: no GUI backend, no global
figure state, safe in worker processes and on machines without a display.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from starshade_msgs_py.requirements import LONGITUDINAL_REQUIREMENT_M
from starshade_msgs_py.stamps import NS_PER_S as NS
from starshade_sim.bag.metrics import RunData, estimation_errors

DPI = 110
THRESHOLD_STYLE = {0.7: ('tab:green', 'inner 0.7 m'), 0.9: ('tab:orange', 'outer 0.9 m'),
                   1.0: ('tab:red', 'limit 1 m')}


def _new(w=8.0, h=5.0):
    fig = Figure(figsize=(w, h), dpi=DPI, layout='constrained')
    FigureCanvasAgg(fig)
    return fig


def _save(fig, out: Path, name: str, paths: list):
    path = out / name
    fig.savefig(path)
    paths.append(str(path))


def _hours_or_seconds(t_s: np.ndarray):
    """Time axis in hours for long runs, seconds for short ones."""
    if len(t_s) and t_s[-1] - t_s[0] > 3 * 3600:
        return t_s / 3600.0, 'sim time (h)'
    return t_s, 'sim time (s)'


def _lateral_trajectory(x: np.ndarray, y: np.ndarray, r: np.ndarray, bi: np.ndarray, burn_corr: np.ndarray, report: dict,
                        out: Path, paths: list[str]) -> None:
    """The seeds' figure: the lateral trajectory in the 1 m disk with the threshold circles and the burns."""
    fig = _new(6.5, 6.5)
    ax = fig.add_subplot()
    ax.plot(x, y, lw=0.6, color='tab:blue', label='true lateral position')
    phi = np.linspace(0, 2 * np.pi, 361)
    for radius, (color, label) in THRESHOLD_STYLE.items():
        ax.plot(radius * np.cos(phi), radius * np.sin(phi), color=color, lw=1.2,
                ls='-' if radius == 1.0 else '--', label=label)
    if len(bi):
        ax.scatter(x[bi[~burn_corr]], y[bi[~burn_corr]], s=18, color='k', zorder=3, label='nominal burn')
        ax.scatter(x[bi[burn_corr]], y[bi[burn_corr]], s=30, marker='x', color='tab:red', zorder=3,
                   label='correction burn')
    lim = max(1.1, float(np.nanmax(r)) * 1.05)
    ax.set(xlim=(-lim, lim), ylim=(-lim, lim), aspect='equal', xlabel='x (m, formation frame)',
           ylabel='y (m, formation frame)',
           title=f'Lateral trajectory, max radius {report["lateral_radius"]["max_m"]:.3f} m')
    ax.grid(alpha=0.3)
    ax.legend(loc='upper right', fontsize=8)
    _save(fig, out, 'lateral_trajectory.png', paths)


def _radius_vs_time(th: np.ndarray, tlabel: str, r: np.ndarray, bi: np.ndarray, burn_corr: np.ndarray, out: Path,
                    paths: list[str]) -> None:
    """Lateral radius versus time with the thresholds and the burns."""
    fig = _new(10, 4.5)
    ax = fig.add_subplot()
    ax.plot(th, r, lw=0.7, color='tab:blue', label='true lateral radius')
    for radius, (color, label) in THRESHOLD_STYLE.items():
        ax.axhline(radius, color=color, ls='-' if radius == 1.0 else '--', lw=1, label=label)
    if len(bi):
        ax.scatter(th[bi], r[bi], s=12, c=np.where(burn_corr, 'tab:red', 'k'), zorder=3, label='burns')
    # Head room above the 1 m line for a one-row legend that hides no data.
    ax.set(xlabel=tlabel, ylabel='radius (m)', title='Lateral radius', ylim=(0, max(1.3, np.nanmax(r) * 1.2)))
    ax.grid(alpha=0.3)
    ax.legend(loc='upper center', fontsize=8, ncol=5)
    _save(fig, out, 'radius_vs_time.png', paths)


def _drift_histogram(report: dict, out: Path, paths: list[str]) -> None:
    """The seeds' histogram: drift times split by whether a correction burn ended the drift."""
    dr = report['drift_times']
    d = np.array(dr['values_s'])
    ended_corr = np.array(dr['ended_by_correction_flags'], dtype=bool)
    fig = _new(8, 4.5)
    ax = fig.add_subplot()
    if len(d):
        bins = np.linspace(0, max(d.max(), dr['ideal_s'] or 0) * 1.05 + 1, 30)
        ax.hist([d[~ended_corr], d[ended_corr]], bins=bins, stacked=True,
                color=['tab:blue', 'tab:red'],
                label=[f'no correction burn required ({np.sum(~ended_corr)})',
                       f'correction burn required ({np.sum(ended_corr)})'])
        ax.axvline(d.mean(), color='k', ls='-', lw=1, label=f'mean {d.mean():.0f} s')
    if dr['ideal_s']:
        ax.axvline(dr['ideal_s'], color='tab:green', ls='--', lw=1.2, label=f'ideal 4√(R/a) = {dr["ideal_s"]:.0f} s')
    ax.set(xlabel='drift time between burns (s)', ylabel='count',
           title='Drift times between thruster burns' + ('' if len(d) else ' (fewer than two burns)'))
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    _save(fig, out, 'drift_histogram.png', paths)


def _longitudinal_error(data: RunData, th: np.ndarray, tlabel: str, report: dict, out: Path, paths: list[str]) -> None:
    """Longitudinal error z − d versus time with the ±250 km band."""
    lon = report['longitudinal']
    dz = data.truth_pos[:, 2] - lon['nominal_distance_m']
    fig = _new(10, 4.5)
    ax = fig.add_subplot()
    ax.plot(th, dz / 1e3, lw=0.8, color='tab:blue', label='z − d (true)')
    for s in (1, -1):
        ax.axhline(s * LONGITUDINAL_REQUIREMENT_M / 1e3, color='tab:red', lw=1, label='±250 km' if s > 0 else None)
    ax.set(xlabel=tlabel, ylabel='longitudinal error (km)',
           title=f'Longitudinal error (d = {lon["nominal_distance_m"] / 1e6:.4f} Mm, {lon["distance_source"]})')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, out, 'longitudinal_error.png', paths)


def _estimation_errors(data: RunData, out: Path, paths: list[str]) -> None:
    """Estimation errors with the filter's 3σ envelopes (3 quantities × 3 axes)."""
    _, series = estimation_errors(data)
    if series:
        fig = _new(12, 8)
        axes = fig.subplots(3, 3, sharex=True)
        units = {'position_m': ('position', 'm'), 'velocity_mps': ('velocity', 'm/s'),
                 'acceleration_mps2': ('acceleration', 'm/s²')}
        for row, key in enumerate(units):
            for col, axis in enumerate('xyz'):
                ax = axes[row, col]
                if key not in series:
                    ax.set_visible(False)
                    continue
                tt, err, s3 = series[key]
                tx, tl = _hours_or_seconds(tt / NS)
                ax.plot(tx, err[:, col], lw=0.5, color='tab:blue')
                ax.plot(tx, s3[:, col], lw=0.8, color='tab:red')
                ax.plot(tx, -s3[:, col], lw=0.8, color='tab:red')
                ax.set_title(f'{units[key][0]} {axis}', fontsize=9)
                ax.set_ylabel(units[key][1], fontsize=8)
                ax.grid(alpha=0.3)
                if row == 2:
                    ax.set_xlabel(tl, fontsize=8)
        fig.suptitle('Estimation error (estimate − truth, blue) and filter 3σ (red)')
        _save(fig, out, 'estimation_errors.png', paths)


def _thruster_on_times(burns: list[dict], out: Path, paths: list[str]) -> None:
    """Thruster on-times per burn."""
    on = np.array([b['on_times_s'] for b in burns if 'on_times_s' in b])
    fig = _new(10, 4.5)
    ax = fig.add_subplot()
    if len(on):
        im = ax.imshow(on.T * 1e3, aspect='auto', origin='lower', cmap='viridis', interpolation='nearest',
                       extent=(0.5, len(on) + 0.5, -0.5, on.shape[1] - 0.5))
        fig.colorbar(im, ax=ax, label='on-time (ms)')
    ax.set(xlabel='burn number', ylabel='thruster index', title='Thruster on-times per burn')
    _save(fig, out, 'thruster_on_times.png', paths)


def make_plots(data: RunData, report: dict, out: Path) -> list[str]:
    """Write every figure into `out`; returns their paths."""
    out = Path(out)
    paths: list[str] = []
    t = data.truth_t / NS
    x, y = data.truth_pos[:, 0], data.truth_pos[:, 1]
    r = np.hypot(x, y)
    burns = report['burns']
    burn_t = np.array([b['t_s'] for b in burns])
    burn_corr = np.array([b['reason'] == 'correction' for b in burns], dtype=bool)
    # Truth position at each burn decision (nearest truth sample).
    bi = np.clip(np.searchsorted(data.truth_t, (burn_t * NS).astype(np.int64)), 0, len(t) - 1) if len(burns) else np.zeros(0, int)

    th, tlabel = _hours_or_seconds(t)
    _lateral_trajectory(x, y, r, bi, burn_corr, report, out, paths)
    _radius_vs_time(th, tlabel, r, bi, burn_corr, out, paths)
    _drift_histogram(report, out, paths)
    _longitudinal_error(data, th, tlabel, report, out, paths)
    _estimation_errors(data, out, paths)
    _thruster_on_times(burns, out, paths)
    return paths
