"""Campaign report from the run files alone: `DIR/campaign.json` (every number), `DIR/campaign.md`
(tables, linking the plots) and `DIR/plots/*.png`.

Conventions, matching `summary.RunStats`: the drifts of a run are the intervals between its
successive burns (the stretch before the first burn starts from the dispersed initial state and is
not a drift); a drift "needed a correction burn" when the burn that ends it is an 'outer' one (the
starshade reached the outer threshold), otherwise it ended nominally ('inner'). The ideal drift is
4√(R/a) with R the targeting radius and a the run's mean true lateral acceleration. Drift-time loss
of a run = its ideal drift − its mean drift (negative: the run drifted longer than 4√(R/a)).

The loss is split three ways, because its parts have different causes: drifts ended by a
correction burn (rare, each ~500 s short, and whether a run gets one depends on all factors at
once); the start-up transient, nominal drifts that begin before SETTLE_S while the estimator still
works off the dispersed initial state and estimate; and the steady state, nominal drifts that begin
after SETTLE_S, where a per-run bias (e.g. the mass error) acts the same way on every drift. The
sensitivity ranks factors on the steady-state loss and also reports the other two.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from starshade_msgs_py import jsonio
from starshade_msgs_py.requirements import (
    CORRECTION_REASON,
    LATERAL_REQUIREMENT_M,
    LONGITUDINAL_REQUIREMENT_M,
    classify_drifts,
)
from starshade_msgs_py.topics import NODE_ENV, NODE_RANGE, NODE_SHEAR
from starshade_sim.mc.campaign import BASELINE, NO_DISPERSIONS, CampaignConfig, is_complete, load_sessions

SETTLE_S = 1800.0    # drifts starting later than this are past the start-up transient (see above)
PLOTS = {
    'requirements': 'per-requirement pass count',
    'max_lateral': 'max lateral radius per run',
    'drift_histogram': 'drift times between burns, split by whether a correction burn was needed',
    'drift_vs_ideal': 'mean drift per run against the ideal 4√(R/a)',
    'delta_v': 'Δv and propellant per run',
    'sensitivity': 'which dispersed parameter drives the drift-time loss',
    'convergence': 'convergence of the statistics with the number of runs',
}


def _drifts(summary: dict[str, Any]):
    return classify_drifts(summary['burn_times_s'], [r == CORRECTION_REASON for r in summary['burn_reasons']])


def split_drifts(summary: dict[str, Any]) -> tuple[list[float], list[float]]:
    """(nominal drifts, drifts ended by a correction burn) of one run, from its burn list."""
    drifts = _drifts(summary)
    return [float(x) for x in drifts.nominal_s], [float(x) for x in drifts.corrected_s]


def steady_drifts(summary: dict[str, Any]) -> list[float]:
    """Nominal drifts of one run that start after SETTLE_S."""
    return [float(x) for x in _drifts(summary).steady_nominal_s(SETTLE_S)]


def mean_drifts(summary: dict[str, Any]) -> dict[str, float]:
    """A run's mean drift over all its drifts, its nominal ones and its steady-state ones."""
    steady = steady_drifts(summary)
    return {'all': jsonio.as_float(summary['mean_drift_s']), 'nominal': jsonio.as_float(summary['mean_nominal_drift_s']),
            'steady': float(np.mean(steady)) if steady else math.nan}


LOSSES = ('steady', 'nominal', 'all')


def run_features(record: dict[str, Any]) -> list[tuple[str, str, float]]:
    """(factor, feature, value): scalar summaries of one run's drawn dispersions, grouped by the
    `dispersions.FACTORS` factor that draws them. Vectors are reduced to what could plausibly act on
    the drift: lateral norms, the mean unknown thrust bias (a net Δv scale error; per-thruster noise
    averages out over the 16 thrusters), RMS tilts."""
    d = record['run_info']['dispersions']
    env, shear, range_ = d[NODE_ENV], d[NODE_SHEAR], d[NODE_RANGE]
    pos, vel = np.array(env['dispersion.initial_position_offset_m']), np.array(env['dispersion.initial_velocity_offset_mps'])
    mag = np.array(env['dispersion.thrust_magnitude_bias_unknown'])
    tilt = np.array(env['dispersion.thrust_angle_bias_unknown_rad'])
    e = np.array(record['estimate_error'])
    return [
        ('initial_state', 'true lateral position offset ‖xy‖ (m)', float(np.hypot(*pos[:2]))),
        ('initial_state', 'true lateral velocity offset ‖xy‖ (m/s)', float(np.hypot(*vel[:2]))),
        ('initial_state', 'true longitudinal position offset (m)', float(pos[2])),
        ('initial_state', 'true longitudinal velocity offset (m/s)', float(vel[2])),
        ('mass_knowledge', 'propellant mass error, true − known (kg)', float(env['dispersion.propellant_mass_error_kg'])),
        ('thruster_magnitude_bias', 'mean unknown thrust magnitude bias', float(mag.mean())),
        ('thruster_magnitude_bias', 'RMS unknown thrust magnitude bias', float(np.sqrt(np.mean(mag ** 2)))),
        ('thruster_angle_bias', 'RMS unknown thrust tilt (rad)', float(np.sqrt(np.mean(tilt ** 2)))),
        ('sensor_timing', 'shear sample period error (s)', float(shear['dispersion.clock_period_error_s'])),
        ('sensor_timing', 'shear time-tag bias (s)', float(shear['dispersion.time_tag_bias_s'])),
        ('sensor_timing', 'range time-tag bias (s)', float(range_['dispersion.time_tag_bias_s'])),
        ('initial_estimate', 'lateral position error ‖xy‖ (m)', float(np.hypot(*e[0:2]))),
        ('initial_estimate', 'lateral velocity error ‖xy‖ (m/s)', float(np.hypot(*e[3:5]))),
        ('initial_estimate', 'lateral acceleration error ‖xy‖ (m/s²)', float(np.hypot(*e[6:8]))),
    ]


def _pearson(x: np.ndarray, y: np.ndarray) -> float:
    if len(x) < 3 or np.std(x) == 0 or np.std(y) == 0:
        return float('nan')
    return float(np.corrcoef(x, y)[0, 1])


def _stats(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return {'n': 0, 'mean': math.nan, 'std': math.nan, 'min': math.nan, 'max': math.nan}
    return {'n': int(a.size), 'mean': float(a.mean()), 'std': float(a.std(ddof=1)) if a.size > 1 else 0.0,
            'min': float(a.min()), 'max': float(a.max())}


def correlation_sensitivity(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Pearson correlation of each run's drift-time losses (LOSSES, see the module docstring) with
    each drawn feature, signed and in magnitude (an error of either sign can cost drift time); a
    factor scores its best feature on the steady-state loss."""
    runs = [r for r in records if is_complete(r)
            and all(math.isfinite(v) for v in mean_drifts(r['summary']).values())]
    losses = {k: np.array([jsonio.as_float(r['summary']['ideal_drift_s']) - mean_drifts(r['summary'])[k] for r in runs])
              for k in LOSSES}
    table = [run_features(r) for r in runs]
    features: list[dict[str, Any]] = []
    factors: dict[str, dict[str, Any]] = {}
    for j, (factor, name, _) in enumerate(table[0] if table else []):
        x = np.array([row[j][2] for row in table])
        r = {k: _pearson(x, y) for k, y in losses.items()}
        r_abs = {k: _pearson(np.abs(x), y) for k, y in losses.items()}
        best = max((v for v in (r['steady'], r_abs['steady']) if math.isfinite(v)), key=abs, default=math.nan)
        features.append({'factor': factor, 'feature': name, 'r': r, 'r_abs': r_abs, 'best_r': best})
        if math.isfinite(best) and abs(best) > abs(factors.get(factor, {}).get('best_r', 0.0)):
            factors[factor] = {'best_r': best, 'feature': name}
    ranking = sorted(factors, key=lambda f: -abs(factors[f]['best_r']))
    # |r| above ~2/√n is unlikely (p < 0.05) for an unrelated parameter.
    return {'n_runs': len(runs), 'significance_r': 2.0 / math.sqrt(len(runs)) if runs else math.nan,
            'loss_s': {k: _stats(v.tolist()) for k, v in losses.items()}, 'features': features,
            'factors': factors, 'ranking': ranking, 'driving_factor': ranking[0] if ranking else None}


def ofat_sensitivity(by_variant: dict[str, list[dict[str, Any]]]) -> dict[str, Any] | None:
    """One-factor-at-a-time: for each variant, the paired change of mean drift against the baseline
    runs with the same seeds, and the run-to-run spread of the runs' steady-state mean drift with
    that factor switched off (see the module docstring)."""
    base = {r['index']: r['summary'] for r in by_variant.get(BASELINE, []) if is_complete(r)}

    def finite(summary):
        return all(math.isfinite(v) for v in mean_drifts(summary).values())

    def spread(values):
        return float(np.std(values, ddof=1)) if len(values) > 1 else 0.0
    variants = {}
    for name, records in by_variant.items():
        if name == BASELINE:
            continue
        pairs = [(r['summary'], base[r['index']]) for r in records if is_complete(r) and r['index'] in base
                 and finite(r['summary']) and finite(base[r['index']])]
        if not pairs:
            continue
        variants[name] = {
            'n_runs': len(pairs),
            'mean_drift_s': float(np.mean([jsonio.as_float(v['mean_drift_s']) for v, _ in pairs])),
            'baseline_mean_drift_s': float(np.mean([jsonio.as_float(b['mean_drift_s']) for _, b in pairs])),
            'mean_drift_change_s': float(np.mean([jsonio.as_float(v['mean_drift_s']) - jsonio.as_float(b['mean_drift_s']) for v, b in pairs])),
            'steady_drift_s': float(np.mean([mean_drifts(v)['steady'] for v, _ in pairs])),
            'baseline_steady_drift_s': float(np.mean([mean_drifts(b)['steady'] for _, b in pairs])),
            'steady_drift_spread_s': spread([mean_drifts(v)['steady'] for v, _ in pairs]),
            'baseline_steady_drift_spread_s': spread([mean_drifts(b)['steady'] for _, b in pairs]),
            'correction_burns': int(sum(v['correction_burns'] for v, _ in pairs)),
            'baseline_correction_burns': int(sum(b['correction_burns'] for _, b in pairs)),
            'requirement_met': int(sum(v['requirement_met'] for v, _ in pairs)),
        }
    if not variants:
        return None
    factors = [n for n in variants if n != NO_DISPERSIONS]
    # The factor whose removal shrinks the run-to-run spread of steady-state drift the most drives it.
    driving = min(factors, key=lambda n: variants[n]['steady_drift_spread_s'], default=None)
    return {'variants': variants, 'driving_factor': driving[3:] if driving else None}


def convergence(records: list[dict[str, Any]]) -> dict[str, list[float]]:
    """Running statistics over the first n runs (run-index order), n = 1..N."""
    runs = [r['summary'] for r in records if is_complete(r)]
    pooled: list[float] = []
    means: list[float] = []
    out: dict[str, list[Any]] = {'n': [], 'pooled_mean_drift_s': [], 'mean_of_run_means_s': [],
                                  'run_means_95ci_s': [], 'max_lateral_m': [], 'pass_fraction': []}
    worst, passed = 0.0, 0
    for n, s in enumerate(runs, start=1):
        pooled += s['drift_times_s']
        if math.isfinite(jsonio.as_float(s['mean_drift_s'])):
            means.append(s['mean_drift_s'])
        worst = max(worst, s['max_lateral_m'])
        passed += bool(s['requirement_met'])
        out['n'].append(n)
        out['pooled_mean_drift_s'].append(float(np.mean(pooled)) if pooled else math.nan)
        out['mean_of_run_means_s'].append(float(np.mean(means)) if means else math.nan)
        out['run_means_95ci_s'].append(1.96 * float(np.std(means, ddof=1)) / math.sqrt(len(means))
                                       if len(means) > 1 else math.nan)
        out['max_lateral_m'].append(worst)
        out['pass_fraction'].append(passed / n)
    return out


def summarize(config: CampaignConfig, by_variant: dict[str, list[dict[str, Any]]],
              sessions: Sequence[dict[str, Any]] = ()) -> dict[str, Any]:
    """Every number of the report (campaign.json)."""
    records = by_variant.get(BASELINE, [])
    ok = [r for r in records if is_complete(r)]
    s = [r['summary'] for r in ok]
    hours = config.duration_s / 3600.0
    nominal, corrected = [], []
    for x in s:
        a, b = split_drifts(x)
        nominal += a
        corrected += b
    drifts = nominal + corrected
    steady = [d for x in s for d in steady_drifts(x)]
    ideal = float(np.mean([jsonio.as_float(x['ideal_drift_s']) for x in s])) if s else math.nan
    pooled = float(np.mean(drifts)) if drifts else math.nan
    dv, prop = [x['delta_v_total_mps'] for x in s], [x['propellant_used_kg'] for x in s]
    rss = [x.get('peak_rss_mb', x.get('peak_rss_total_mb')) for x in s]
    rss = [v for v in rss if v is not None]
    return {
        'config': config.to_json(),
        'runs': {'planned': config.runs, 'recorded': len(records), 'completed': len(ok),
                 'failed': [{'index': r['index'], 'seed': r['seed'], 'error': r['error']}
                            for r in records if not is_complete(r)]},
        'requirements': {
            'lateral_m': LATERAL_REQUIREMENT_M, 'longitudinal_m': LONGITUDINAL_REQUIREMENT_M,
            'lateral_met': sum(bool(x['lateral_requirement_met']) for x in s),
            'longitudinal_met': sum(bool(x['longitudinal_requirement_met']) for x in s),
            'both_met': sum(bool(x['requirement_met']) for x in s),
            'all_runs_met': bool(s) and len(ok) == config.runs and all(x['requirement_met'] for x in s),
        },
        'max_lateral_m': {**_stats([x['max_lateral_m'] for x in s]), 'per_run': [x['max_lateral_m'] for x in s]},
        'max_abs_longitudinal_m': _stats([x['max_abs_longitudinal_m'] for x in s]),
        'drift': {
            'pooled_mean_s': pooled, 'ideal_s': ideal,
            'ratio_to_ideal': pooled / ideal if ideal and math.isfinite(ideal) else math.nan,
            'within_10pct_of_ideal': bool(math.isfinite(pooled) and abs(pooled / ideal - 1.0) <= 0.10),
            'all': _stats(drifts), 'nominal': _stats(nominal), 'after_correction': _stats(corrected),
            'steady_nominal': _stats(steady), 'settle_s': SETTLE_S,
            'per_run_mean_s': [x['mean_drift_s'] for x in s], 'per_run_ideal_s': [x['ideal_drift_s'] for x in s],
            'mean_lateral_accel_mps2': float(np.mean([jsonio.as_float(x['mean_lateral_accel_mps2']) for x in s])) if s else math.nan,
        },
        'burns': {'per_run': _stats([x['burns'] for x in s]),
                  'correction_total': int(sum(x['correction_burns'] for x in s)),
                  'total': int(sum(x['burns'] for x in s)),
                  'runs_with_correction': int(sum(x['correction_burns'] > 0 for x in s))},
        'delta_v_mps': {'per_run': _stats(dv), 'per_hour': _stats([v / hours for v in dv]), 'values': dv},
        'propellant_kg': {'per_run': _stats(prop), 'per_hour': _stats([v / hours for v in prop]), 'values': prop},
        'faults': {'runs_with_faults': int(sum(bool(x['faults']) for x in s)),
                   'total': int(sum(len(x['faults']) for x in s))},
        'sensitivity': {'correlation': correlation_sensitivity(ok), 'ofat': ofat_sensitivity(by_variant)},
        'convergence': convergence(records),
        'timing': {'sessions': list(sessions), 'run_wall_s': _stats([r['wall_s'] for r in ok]),
                   'run_cpu_s': _stats([r['cpu_s'] for r in ok if 'cpu_s' in r]),
                   'peak_rss_mb_max': max(rss) if rss else None},
    }


def write_report(out: Path, config: CampaignConfig, by_variant: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Write campaign.json, plots/*.png and campaign.md; return the numbers."""
    report = summarize(config, by_variant, load_sessions(out))
    jsonio.write_json(out / 'campaign.json', report, indent=1)
    plots = out / 'plots'
    plots.mkdir(exist_ok=True)
    _plot_all(report, by_variant, plots)
    (out / 'campaign.md').write_text(markdown(report))
    return report


# ----------------------------------------------------------------------------- markdown

def results_table(report: dict[str, Any]) -> str:
    """The headline table (also pasted into docs/monte_carlo.md)."""
    r, d, q = report['runs'], report['drift'], report['requirements']
    dv, pr, b = report['delta_v_mps'], report['propellant_kg'], report['burns']
    lat, lon = report['max_lateral_m'], report['max_abs_longitudinal_m']
    corr = report['sensitivity']['correlation']
    ofat = report['sensitivity']['ofat']
    rows = [
        ('runs completed / planned', f"{r['completed']} / {r['planned']}" + (f" ({len(r['failed'])} failed)" if r['failed'] else '')),
        ('lateral ≤ 1 m met', f"{q['lateral_met']} / {r['completed']}"),
        ('longitudinal ≤ ±250 km met', f"{q['longitudinal_met']} / {r['completed']}"),
        ('max lateral radius: worst / mean', f"{lat['max']:.3f} m / {lat['mean']:.3f} m"),
        ('max longitudinal error: worst', f"{lon['max'] / 1e3:.1f} km"),
        ('mean lateral acceleration', f"{d['mean_lateral_accel_mps2'] * 1e6:.2f} µm/s²"),
        ('mean drift (all drifts) / ideal 4√(R/a)',
         f"{d['pooled_mean_s']:.0f} s / {d['ideal_s']:.0f} s ({100 * (d['ratio_to_ideal'] - 1):+.1f} %)"),
        ('drifts: nominal / ended by correction burn',
         f"{d['nominal']['n']} (mean {d['nominal']['mean']:.0f} s) / {d['after_correction']['n']}"
         + (f" (mean {d['after_correction']['mean']:.0f} s)" if d['after_correction']['n'] else '')),
        (f"mean nominal drift starting after {d['settle_s']:.0f} s (steady state)",
         f"{d['steady_nominal']['mean']:.0f} s ({100 * (d['steady_nominal']['mean'] / d['ideal_s'] - 1):+.1f} %)"),
        ('burns per run (mean)', f"{b['per_run']['mean']:.1f}; runs with a correction burn: {b['runs_with_correction']}"),
        ('Δv per run: mean ± std (max)', f"{dv['per_run']['mean'] * 1e3:.1f} ± {dv['per_run']['std'] * 1e3:.1f} mm/s "
                                         f"({dv['per_run']['max'] * 1e3:.1f}); {dv['per_hour']['mean'] * 1e3:.1f} mm/s/h"),
        ('propellant per run: mean (max)', f"{pr['per_run']['mean'] * 1e3:.0f} g ({pr['per_run']['max'] * 1e3:.0f} g); "
                                           f"{pr['per_hour']['mean'] * 1e3:.1f} g/h"),
    ]
    if corr['driving_factor']:
        f = corr['factors'][corr['driving_factor']]
        rows.append(('strongest correlation with steady-state drift loss',
                     f"{corr['driving_factor']}: r = {f['best_r']:+.2f} ({f['feature']})"))
    if ofat and ofat['driving_factor']:
        rows.append(('driving factor, one factor at a time (largest cut in steady-state drift spread)',
                     ofat['driving_factor']))
    return '| quantity | value |\n|---|---|\n' + ''.join(f'| {k} | {v} |\n' for k, v in rows)


def _md_timing(report: dict[str, Any]) -> list[str]:
    """Sessions and per-run cost."""
    lines: list[str] = []
    t = report['timing']
    if t['sessions']:
        lines += ['Sessions (runs of sensitivity variants included):', '']
        for ts in t['sessions']:
            rate = f", {ts['runs_per_min']:.1f} runs/min" if ts['runs_per_min'] else ''
            lines.append(f"- {ts['finished_utc']}: {ts['runs_executed']} runs executed, {ts['runs_skipped']} "
                         f"skipped, {ts['runs_failed']} failed, in {ts['wall_s']:.0f} s on {ts['workers']} "
                         f"workers{rate}" + (f"; `{ts['command']}`" if ts['command'] else '')
                         + _code_note(ts.get('code')))
        versions = {(ts.get('code') or {}).get('src_sha256') for ts in t['sessions']} - {None}
        if len(versions) > 1:
            lines.append('**Warning:** these sessions ran different source code (src_sha256 in '
                         'sessions.jsonl); runs of different sessions are not comparable.')
        lines.append('')
    if t['run_wall_s']['n']:
        cpu = f", {t['run_cpu_s']['mean']:.1f} s CPU of the worker" if t['run_cpu_s']['n'] else ''
        lines += [f"Per baseline run: {t['run_wall_s']['mean']:.1f} s wall (max {t['run_wall_s']['max']:.1f} s){cpu}; "
                  f"peak RSS {t['peak_rss_mb_max']:.0f} MB (in-process: of the worker process; DDS: of all "
                  f"node processes of one run).", '']
    return lines


def _md_failed(report: dict[str, Any]) -> list[str]:
    """The runs that failed, with their errors."""
    lines: list[str] = []
    if report['runs']['failed']:
        lines += ['## Failed runs', ''] + [f"- run {f['index']} (seed {f['seed']}): {f['error']}"
                                           for f in report['runs']['failed']] + ['']
    return lines


def _md_sensitivity(report: dict[str, Any]) -> list[str]:
    """Correlation and one-factor-at-a-time sensitivity tables."""
    lines: list[str] = []
    corr = report['sensitivity']['correlation']
    ls = corr['loss_s']
    lines += ['## Sensitivity: correlation of drift-time loss with each drawn parameter', '',
              f"{corr['n_runs']} runs. Loss = ideal − mean drift of a run over its steady-state drifts (nominal, "
              f"starting after {SETTLE_S:.0f} s; ranks the factors), over all its nominal drifts, and over all its "
              f"drifts; their means: {ls['steady']['mean']:+.1f} s, {ls['nominal']['mean']:+.1f} s, "
              f"{ls['all']['mean']:+.1f} s (run-to-run std {ls['steady']['std']:.1f} s, {ls['nominal']['std']:.1f} s, "
              f"{ls['all']['std']:.1f} s). |r| above {corr['significance_r']:.2f} is unlikely for an unrelated "
              f"parameter (p < 0.05). r: signed value, r|x|: magnitude.", '',
              '| factor | feature | r steady | r\\|x\\| steady | r nominal | r\\|x\\| nominal | r all | r\\|x\\| all |',
              '|---|---|---|---|---|---|---|---|']
    lines += [f"| {f['factor']} | {f['feature']} | " + ' | '.join(f"{f[kind][k]:+.2f}" for k in LOSSES
                                                               for kind in ('r', 'r_abs')) + ' |'
              for f in corr['features']]
    ofat = report['sensitivity']['ofat']
    if ofat:
        lines += ['', "## Sensitivity: one factor at a time (same seeds, one factor's 3σ zeroed)", '',
                  '| variant | runs | mean drift (baseline) | change | steady-state drift (baseline) | its run-to-run '
                  'spread (baseline) | correction burns (baseline) | requirement met |',
                  '|---|---|---|---|---|---|---|---|']
        for name, v in ofat['variants'].items():
            lines.append(f"| {name} | {v['n_runs']} | {v['mean_drift_s']:.0f} s ({v['baseline_mean_drift_s']:.0f} s) | "
                         f"{v['mean_drift_change_s']:+.1f} s | {v['steady_drift_s']:.1f} s ({v['baseline_steady_drift_s']:.1f} s) | "
                         f"{v['steady_drift_spread_s']:.1f} s ({v['baseline_steady_drift_spread_s']:.1f} s) | "
                         f"{v['correction_burns']} ({v['baseline_correction_burns']}) | {v['requirement_met']} / {v['n_runs']} |")
    return lines


def _md_convergence(report: dict[str, Any]) -> list[str]:
    """The statistics against the number of runs."""
    lines: list[str] = []
    conv = report['convergence']
    if conv['n']:
        lines += ['', '## Convergence', '', '| runs | pooled mean drift | mean of run means ± 95 % | worst max radius |',
                  '|---|---|---|---|']
        n = len(conv['n'])
        for k in sorted({max(1, round(n * f)) for f in (0.25, 0.5, 0.75, 1.0)}):
            lines.append(f"| {k} | {conv['pooled_mean_drift_s'][k - 1]:.0f} s | {conv['mean_of_run_means_s'][k - 1]:.0f}"
                         f" ± {conv['run_means_95ci_s'][k - 1]:.0f} s | {conv['max_lateral_m'][k - 1]:.3f} m |")
    return lines


def markdown(report: dict[str, Any]) -> str:
    """The report as Markdown."""
    c = report['config']
    lines = [f"# Monte Carlo campaign: {c['runs']} × {c['duration_s']:.0f} s, seed {c['seed']}", '',
             f"Scenario: `{c['scenario'] or 'worst_case.yaml (packaged)'}`, mode {c['mode']}"
             + (f", overrides {c['overrides']}" if c['overrides'] else '') + '.', '']
    lines += [results_table(report), '']
    lines += _md_timing(report) + _md_failed(report) + _md_sensitivity(report) + _md_convergence(report)
    lines += ['', '## Plots', ''] + [f'- {title}: ![{name}](plots/{name}.png)' for name, title in PLOTS.items()]
    return '\n'.join(lines) + '\n'


def _code_note(code: dict[str, Any] | None) -> str:
    if not code or not code.get('commit'):
        return ''
    modified = code['modified_src']
    return f"; code {code['commit'][:10]}" + (f" + uncommitted changes to {', '.join(modified)}" if modified else '')


# ----------------------------------------------------------------------------- plots

def _fig_requirements(plt: Any, report: dict[str, Any], ok: list[dict[str, Any]], idx: list[int]) -> Any:
    """Runs meeting each requirement."""
    q, n = report['requirements'], report['runs']['completed']
    fig, ax = plt.subplots(figsize=(5, 3.5))
    labels = ['lateral ≤ 1 m', 'longitudinal ≤ ±250 km', 'both']
    counts = [q['lateral_met'], q['longitudinal_met'], q['both_met']]
    ax.bar(labels, counts, color=['C0', 'C1', 'C2'])
    ax.axhline(report['runs']['planned'], color='k', ls='--', lw=1, label='runs planned')
    for i, c in enumerate(counts):
        ax.text(i, c, f'{c}/{n}', ha='center', va='bottom')
    ax.set_ylabel('runs meeting the requirement')
    ax.legend(loc='lower right')
    return fig


def _fig_max_lateral(plt: Any, report: dict[str, Any], ok: list[dict[str, Any]], idx: list[int]) -> Any:
    """Largest lateral radius of every run against the thresholds."""
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.bar(idx, report['max_lateral_m']['per_run'], color='C0')
    for y, style, label in ((1.0, 'r-', 'requirement 1 m'), (0.9, 'k--', 'outer threshold 0.9 m'),
                            (0.7, 'k:', 'inner threshold 0.7 m')):
        ax.axhline(y, color=style[0], ls=style[1:], lw=1, label=label)
    ax.set_xlabel('run index')
    ax.set_ylabel('max lateral radius (m)')
    ax.set_ylim(0, 1.1)
    ax.legend(loc='lower right', fontsize=8)
    return fig


def _fig_drift_histogram(plt: Any, report: dict[str, Any], ok: list[dict[str, Any]], idx: list[int]) -> Any:
    """The seeds' histogram over all runs: drifts split by whether a correction ended them."""
    d = report['drift']
    nominal, corrected = [], []
    for r in ok:
        a, b = split_drifts(r['summary'])
        nominal += a
        corrected += b
    fig, ax = plt.subplots(figsize=(7, 4))
    everything = nominal + corrected
    if everything:
        bins = np.linspace(min(everything), max(everything), 40).tolist()
        ax.hist([nominal, corrected], bins=bins, stacked=True, color=['C0', 'C3'],
                label=[f'no correction burn required ({len(nominal)})', f'correction burn required ({len(corrected)})'])
    ax.axvline(d['ideal_s'], color='k', ls='--', lw=1, label=f"ideal 4√(R/a) = {d['ideal_s']:.0f} s")
    ax.axvline(d['pooled_mean_s'], color='C2', lw=1.5, label=f"mean {d['pooled_mean_s']:.0f} s")
    ax.set_xlabel('drift time between burns (s)')
    ax.set_ylabel('drifts')
    ax.legend(fontsize=8)
    return fig


def _fig_drift_vs_ideal(plt: Any, report: dict[str, Any], ok: list[dict[str, Any]], idx: list[int]) -> Any:
    """Each run's mean drift against its ideal 4√(R/a)."""
    d = report['drift']
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ideal = np.array(d['per_run_ideal_s'])
    ax.plot(idx, d['per_run_mean_s'], 'o', ms=4, label='mean drift of the run')
    ax.plot(idx, ideal, 'k-', lw=1, label='ideal 4√(R/a) of the run')
    ax.fill_between(idx, 0.9 * ideal, 1.1 * ideal, color='k', alpha=0.1, label='ideal ± 10 %')
    ax.set_xlabel('run index')
    ax.set_ylabel('drift time (s)')
    ax.legend(fontsize=8)
    return fig


def _fig_delta_v(plt: Any, report: dict[str, Any], ok: list[dict[str, Any]], idx: list[int]) -> Any:
    """Δv and propellant of every run."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.5))
    hours = report['config']['duration_s'] / 3600.0
    a1.bar(idx, np.array(report['delta_v_mps']['values']) * 1e3, color='C0')
    a1.set_ylabel('Δv per run (mm/s)')
    a2.bar(idx, np.array(report['propellant_kg']['values']) * 1e3, color='C1')
    a2.set_ylabel('propellant per run (g)')
    for a, key, unit in ((a1, 'delta_v_mps', 'mm/s/h'), (a2, 'propellant_kg', 'g/h')):
        a.set_xlabel('run index')
        a.set_title(f"mean {report[key]['per_hour']['mean'] * 1e3:.1f} {unit} over {hours:g} h", fontsize=9)
    return fig


def _fig_sensitivity(plt: Any, report: dict[str, Any], ok: list[dict[str, Any]], idx: list[int]) -> Any:
    """Which drawn parameter drives the drift-time loss (correlation; one factor at a time)."""
    corr, ofat = report['sensitivity']['correlation'], report['sensitivity']['ofat']
    fig, axes = plt.subplots(1, 2 if ofat else 1, figsize=(11 if ofat else 6, 4), squeeze=False)
    feats = corr['features']
    a = axes[0][0]
    a.barh([f"{f['factor']}: {f['feature']}" for f in feats], [abs(f['best_r']) for f in feats], color='C0')
    a.axvline(corr['significance_r'], color='k', ls='--', lw=1, label='p = 0.05')
    a.set_xlabel('|r| with steady-state drift-time loss')
    a.tick_params(axis='y', labelsize=7)
    a.invert_yaxis()
    a.legend(fontsize=8)
    if ofat:
        a = axes[0][1]
        names = list(ofat['variants'])
        a.barh(names, [ofat['variants'][k]['mean_drift_change_s'] for k in names], color='C1',
               label='change of mean drift')
        a.barh(names, [ofat['variants'][k]['steady_drift_spread_s'] - ofat['variants'][k]['baseline_steady_drift_spread_s']
                       for k in names], color='C2', alpha=0.6, height=0.4,
               label='change of run-to-run spread of steady-state drift')
        a.axvline(0, color='k', lw=0.8)
        a.set_xlabel('against the baseline runs of the same seeds (s)')
        a.invert_yaxis()
        a.legend(fontsize=8)
    return fig


def _fig_convergence(plt: Any, report: dict[str, Any], ok: list[dict[str, Any]], idx: list[int]) -> Any:
    """The statistics against the number of runs."""
    d = report['drift']
    conv = report['convergence']
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.5))
    if conv['n']:
        m, ci = np.array(conv['mean_of_run_means_s']), np.array(conv['run_means_95ci_s'])
        a1.plot(conv['n'], conv['pooled_mean_drift_s'], label='pooled mean drift')
        a1.plot(conv['n'], m, label='mean of run means')
        a1.fill_between(conv['n'], m - ci, m + ci, alpha=0.2, color='C1', label='± 95 %')
        a1.axhline(d['ideal_s'], color='k', ls='--', lw=1, label='ideal')
        a2.plot(conv['n'], conv['max_lateral_m'], label='worst max radius so far')
        a2.axhline(1.0, color='r', lw=1, label='requirement')
    a1.set_xlabel('runs')
    a1.set_ylabel('drift (s)')
    a1.legend(fontsize=8)
    a2.set_xlabel('runs')
    a2.set_ylim(0.6, 1.05)
    a2.set_ylabel('max lateral radius (m)')
    a2.legend(fontsize=8)
    return fig


def _plot_all(report: dict[str, Any], by_variant: dict[str, list[dict[str, Any]]], folder: Path) -> None:
    """Write every figure of PLOTS into `folder`."""
    # Imported only when plotting (matplotlib is the slowest import of the campaign tools); the
    # backend must be chosen before pyplot is imported.
    import matplotlib  # noqa: PLC0415
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # noqa: PLC0415

    ok = [r for r in by_variant.get(BASELINE, []) if is_complete(r)]
    idx = [r['index'] for r in ok]
    for name, figure in (('requirements', _fig_requirements), ('max_lateral', _fig_max_lateral),
                         ('drift_histogram', _fig_drift_histogram), ('drift_vs_ideal', _fig_drift_vs_ideal),
                         ('delta_v', _fig_delta_v), ('sensitivity', _fig_sensitivity),
                         ('convergence', _fig_convergence)):
        fig = figure(plt, report, ok, idx)
        fig.tight_layout()
        fig.savefig(folder / f'{name}.png', dpi=110)
        plt.close(fig)
