"""Paired trade studies: two scenarios (A and B) flown on the same run seeds, compared run by run.

Common random numbers. Run i of both sides uses the run seed `run_seed(S, i)`; every per-run
dispersion is drawn from a stream named after it, and every per-event stream (each sensor's jitter
and error, the environment's burn execution errors) from a stream named after its component, all
from that seed alone. So run i of A and run i of B draw identical values for every dispersion and
every stream they share, and a switch that adds draws to one stream leaves the others as they are;
the differences between the two sides of one run come from what the switch changes, not from luck.
That is what makes a paired comparison far sharper than two independent campaigns.

Statistics. For each metric the per-run difference d_i = B_i − A_i over the runs that completed on
both sides (and where the metric is defined on both) gives the mean difference, its 95 %
confidence interval from the paired t distribution, mean(d) ± t_{0.975, n−1}·sd(d)/√n, and the
two-sided p-value of the paired t-test of mean(d) = 0 (both as `scipy.stats.ttest_rel`). The
t interval relies on the mean difference being close to normal, which holds for n ≈ 60 unless
the differences are very heavy-tailed (e.g. a rare correction burn); `requirement_met` is a 0/1
metric, its difference a difference of fractions.

Layout: DIR/a/ and DIR/b/ are ordinary campaign directories (`campaign_config.json`,
`runs/run_NNNN.json`, sessions), so resume, Dask and `--scheduler` work as for campaigns;
DIR/comparison.json, DIR/comparison.md and DIR/plots/paired_<metric>.png are rewritten from them.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from starshade_sim.mc.campaign import BASELINE, CampaignConfig, collect, is_complete, load_sessions, run_campaign
from starshade_sim.mc.report import steady_drifts

SIDES = ('a', 'b')
METRICS: dict[str, str] = {
    'max_lateral_m': 'max lateral radius (m)',
    'mean_drift_s': 'mean drift between burns (s)',
    'steady_state_drift_s': 'mean nominal drift starting after the first 1800 s (s)',
    'delta_v_per_hour_mps': 'Δv per hour (m/s)',
    'propellant_per_hour_kg': 'propellant per hour (kg)',
    'correction_burns': 'correction (outer-threshold) burns per run',
    'requirement_met': 'fraction of runs meeting both requirements',
}


class ComparisonError(ValueError):
    """The two sides cannot be compared (different seeds, runs or durations)."""


def side_configs(a: CampaignConfig, b: CampaignConfig) -> tuple[CampaignConfig, CampaignConfig]:
    """Check that A and B pair up run by run (same campaign seed, runs, duration and mode)."""
    for name in ('seed', 'runs', 'duration_s', 'mode'):
        if getattr(a, name) != getattr(b, name):
            raise ComparisonError(f'sides differ in {name}: {getattr(a, name)} vs {getattr(b, name)}')
    if a.sensitivity or b.sensitivity:
        raise ComparisonError('a comparison has no sensitivity variants')
    return a, b


def run_comparison(a: CampaignConfig, b: CampaignConfig, out: Path, client: Any, progress: bool = True,
                   command: str | None = None, run_fn=None) -> dict[str, dict[str, Any]]:
    """Run (or resume) both sides into DIR/a and DIR/b on `client`; the sessions' timing by side.
    `run_fn` replaces the per-run function (tests)."""
    side_configs(a, b)
    kwargs = {} if run_fn is None else {'run_fn': run_fn}
    return {side: run_campaign(config, out / side, client, progress=progress, command=command, **kwargs)
            for side, config in zip(SIDES, (a, b))}


def run_metrics(summary: dict[str, Any]) -> dict[str, float | None]:
    """The compared metrics of one run's summary; None where a metric is undefined (e.g. no drift
    after the settling time in a short run)."""
    hours = summary['ticks'] / 3600.0
    steady = steady_drifts(summary)

    def finite(x):
        return float(x) if x is not None and math.isfinite(x) else None
    return {
        'max_lateral_m': finite(summary['max_lateral_m']),
        'mean_drift_s': finite(summary['mean_drift_s']),
        'steady_state_drift_s': float(np.mean(steady)) if steady else None,
        'delta_v_per_hour_mps': finite(summary['delta_v_total_mps'] / hours) if hours > 0 else None,
        'propellant_per_hour_kg': finite(summary['propellant_used_kg'] / hours) if hours > 0 else None,
        'correction_burns': float(summary['correction_burns']),
        'requirement_met': 1.0 if summary['requirement_met'] else 0.0,
    }


def paired_t(a: np.ndarray, b: np.ndarray) -> dict[str, Any]:
    """Paired t statistics of b − a.

    Parameters
    ----------
    a, b : numpy.ndarray
        Paired values (same length n).

    Returns
    -------
    dict
        n, a_mean, b_mean, diff_mean, diff_sd, diff_ci95 [lo, hi] and p_value; None where n is too
        small (no interval below 2 pairs). Identical differences (sd = 0) give a zero-width
        interval and p = 1 if they are all zero, else p = 0.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    n = int(d.size)
    out: dict[str, Any] = {'n': n, 'a_mean': float(a.mean()) if n else None,
                           'b_mean': float(b.mean()) if n else None,
                           'diff_mean': float(d.mean()) if n else None,
                           'diff_sd': None, 'diff_ci95': None, 'p_value': None}
    if n < 2:
        return out
    mean, sd = float(d.mean()), float(d.std(ddof=1))
    out['diff_sd'] = sd
    if sd == 0.0:
        out['diff_ci95'] = [mean, mean]
        out['p_value'] = 1.0 if mean == 0.0 else 0.0
        return out
    se = sd / math.sqrt(n)
    half = float(stats.t.ppf(0.975, n - 1)) * se
    out['diff_ci95'] = [mean - half, mean + half]
    out['p_value'] = float(2.0 * stats.t.sf(abs(mean / se), n - 1))
    return out


def summarize(configs: dict[str, CampaignConfig], records: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """comparison.json: both sides' definitions, the paired statistics of every metric and the
    per-run values they come from."""
    by_index = {side: {r['index']: r for r in records[side] if is_complete(r)} for side in SIDES}
    paired = sorted(set(by_index['a']) & set(by_index['b']))
    per_run = {side: {i: run_metrics(by_index[side][i]['summary']) for i in paired} for side in SIDES}
    metrics, values = {}, {}
    for name, description in METRICS.items():
        both = [i for i in paired if per_run['a'][i][name] is not None and per_run['b'][i][name] is not None]
        a = np.array([per_run['a'][i][name] for i in both])
        b = np.array([per_run['b'][i][name] for i in both])
        metrics[name] = {'description': description, **paired_t(a, b)}
        values[name] = {'index': both, 'a': a.tolist(), 'b': b.tolist()}
    c = configs['a']
    return {
        **{side: _side(configs[side], records[side]) for side in SIDES},
        'runs': c.runs, 'paired_runs': len(paired), 'seed': c.seed, 'duration_s': c.duration_s, 'mode': c.mode,
        'statistics': 'paired t: mean of the per-run differences b − a, 95 % interval mean ± '
                      't(0.975, n−1)·sd/√n, two-sided p-value of the paired t-test',
        'metrics': metrics,
        'per_run': values,
    }


def _side(config: CampaignConfig, records: list[dict[str, Any]]) -> dict[str, Any]:
    done = [r for r in records if is_complete(r)]
    return {'scenario': config.scenario or 'packaged worst_case.yaml',
            'scenario_sha256': config.scenario_sha256(),
            'overrides': [list(o) for o in config.overrides],
            'completed': len(done), 'failed': sum(r.get('error') is not None for r in records),
            'sessions': None}


def write_comparison(out: Path, configs: dict[str, CampaignConfig]) -> dict[str, Any]:
    """Collect both sides' runs from DIR/a and DIR/b and (re)write DIR/comparison.json (strict
    JSON: null where a value is undefined), DIR/comparison.md and DIR/plots/."""
    records = {side: collect(configs[side], out / side).get(BASELINE, []) for side in SIDES}
    report = summarize(configs, records)
    for side in SIDES:
        report[side]['sessions'] = load_sessions(out / side)
    (out / 'comparison.json').write_text(json.dumps(_strict(report), indent=1, allow_nan=False) + '\n')
    plots = out / 'plots'
    plots.mkdir(parents=True, exist_ok=True)
    _plot(report, plots)
    (out / 'comparison.md').write_text(markdown(report))
    return report


def _strict(x: Any) -> Any:
    """Non-finite floats as None, numpy values as plain JSON."""
    if isinstance(x, dict):
        return {k: _strict(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_strict(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, (np.integer, np.bool_)):
        return x.item()
    return x


def _fmt(x: float | None, digits: int = 4) -> str:
    return '–' if x is None else f'{x:.{digits}g}'


def table(report: dict[str, Any]) -> str:
    """The metrics as a markdown table (A, B, B − A with its 95 % interval, p)."""
    lines = ['| metric | A | B | B − A | 95 % interval | p | pairs |', '|---|---|---|---|---|---|---|']
    for name, m in report['metrics'].items():
        ci = m['diff_ci95']
        ci_text = '–' if ci is None else f'[{_fmt(ci[0])}, {_fmt(ci[1])}]'
        lines.append(f"| {name} | {_fmt(m['a_mean'])} | {_fmt(m['b_mean'])} | {_fmt(m['diff_mean'])} | "
                     f"{ci_text} | {_fmt(m['p_value'], 2)} | {m['n']} |")
    return '\n'.join(lines)


def markdown(report: dict[str, Any]) -> str:
    """comparison.md."""
    def side(s):
        r = report[s]
        ov = ', '.join(f'{n}.{k}={v}' for n, k, v in r['overrides']) or 'none'
        return f"- **{s.upper()}**: `{r['scenario']}`, overrides: {ov}; {r['completed']} runs completed, {r['failed']} failed"
    plots = '\n'.join(f'- [{name}](plots/paired_{name}.png): paired differences per run, {desc}'
                      for name, desc in METRICS.items())
    return (f"# Paired comparison: B − A\n\n{side('a')}\n{side('b')}\n\n"
            f"{report['paired_runs']} of {report['runs']} run seeds completed on both sides (campaign seed "
            f"{report['seed']}, {report['duration_s']:.0f} s each, {report['mode']}). Run i of both sides "
            f"uses the same run seed (common random numbers).\n\n{table(report)}\n\n"
            f"Statistics: {report['statistics']}.\n\n## Plots\n\n{plots}\n")


def _plot(report: dict[str, Any], folder: Path) -> None:
    # Imported only when plotting, as in the campaign report (matplotlib is the slowest import).
    import matplotlib  # noqa: PLC0415
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # noqa: PLC0415

    for name, desc in METRICS.items():
        v, m = report['per_run'][name], report['metrics'][name]
        fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 3.5), gridspec_kw={'width_ratios': [2, 1]})
        d = np.array(v['b']) - np.array(v['a'])
        ax.bar(v['index'], d, color=np.where(d >= 0, 'C1', 'C0'))
        ax.axhline(0.0, color='k', lw=0.8)
        if m['diff_ci95'] is not None:
            ax.axhline(m['diff_mean'], color='C3', lw=1.2, label=f"mean {m['diff_mean']:.4g}")
            ax.axhspan(*m['diff_ci95'], color='C3', alpha=0.2, label='95 % interval (paired t)')
            ax.legend(fontsize=8, loc='best')
        ax.set_xlabel('run index')
        ax.set_ylabel(f'B − A: {name}')
        ax.set_title(desc, fontsize=9)
        ax2.scatter(v['a'], v['b'], s=12)
        if v['a']:
            lo, hi = min(v['a'] + v['b']), max(v['a'] + v['b'])
            ax2.plot([lo, hi], [lo, hi], 'k--', lw=0.8)
        ax2.set_xlabel('A')
        ax2.set_ylabel('B')
        fig.tight_layout()
        fig.savefig(folder / f'paired_{name}.png', dpi=100)
        plt.close(fig)
