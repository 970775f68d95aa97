"""Bag analysis: the metrics of a formation run, from its rosbag2 bag alone (no ROS install).

`load(bag)` deserialises only the topics the metrics need into numpy arrays (`RunData`);
`analyze(data, ...)` turns them into a JSON-able report; `write_report()` writes report.json and
report.md; `run()` does all of it plus the plots. Conventions (docs/bag_tools.md, docs/design.md):

- All times are header stamps (sim time), never bag log times: the recorder may stamp log times
  with receive time.
- Lateral radius = |(x, y)| of /truth/relative; "time above r" = samples above r × tick period.
- Longitudinal error = z − d with d the nominal telescope–starshade distance.
- Burns come from the controller's `burn` statuses on /diagnostics (reason inner = nominal,
  outer = correction), realised Δv and propellant from the environment's `burn executed`
  statuses; their count is checked against the non-zero /gnc/thruster_cmd messages.
- Drift times are the intervals between consecutive burn decisions, classified two ways:
  by the burn that starts them (after a nominal / after a correction burn) and by the burn that
  ends them (the seeds' histogram: "correction burn required" or not). They are compared with
  the ideal 4·√(R/a), R the targeting radius and a the mean |lateral true acceleration|.
"""
from __future__ import annotations

import argparse
import math
import re
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from starshade_msgs_py import jsonio
from starshade_msgs_py.diagnostics import DiagMessage, is_rejection
from starshade_msgs_py.requirements import (
    CORRECTION_REASON,
    NOMINAL_REASON,
    classify_drifts,
    lateral_met,
    longitudinal_met,
)
from starshade_msgs_py.stamps import NS_PER_S as NS
from starshade_msgs_py.topics import NODE_ALLOCATOR, NODE_CONTROLLER, NODE_ENV, NODE_RECORDER
from starshade_sim.bag.metrics import NEEDED_TOPICS, TOPIC_TYPES, RunData, Status, estimation_errors, load
from starshade_sim.bag.metrics import finite_or_none as _f
from starshade_sim.bag.reader import BagError

# The analysis and its callers name the two data-side pieces through this module too.
__all__ = ['NEEDED_TOPICS', 'TOPIC_TYPES', 'RunData', 'Status', 'analyze', 'estimation_errors', 'load', 'main',
           'render_markdown', 'run']
RADIUS_THRESHOLDS_M = (0.7, 0.9, 1.0)
DEFAULT_TARGETING_RADIUS_M = 0.7
# Without a summary.json or --distance, d is the first true z rounded to this step: the true
# initial longitudinal dispersion is 150 km 3σ, so the guess can be off by up to half a step.
DISTANCE_ROUNDING_M = 100e3
LEVEL_NAMES = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
REASON_NAMES = {NOMINAL_REASON: 'nominal', CORRECTION_REASON: 'correction'}
# How late after the next burn decision an executed burn may still belong to the previous one.
EXEC_SLACK_S = 2.0


# ----------------------------------------------------------------------------- metrics

def _stats(x: np.ndarray) -> dict:
    if len(x) == 0:
        return {'count': 0, 'mean': None, 'min': None, 'max': None}
    return {'count': len(x), 'mean': _f(np.mean(x)), 'min': _f(np.min(x)), 'max': _f(np.max(x))}


def tick_period_s(t_ns: np.ndarray) -> float:
    """The sampling period of a per-tick series (median stamp difference; 1 s if unknown)."""
    if len(t_ns) < 2:
        return 1.0
    return float(np.median(np.diff(t_ns))) / NS


def _fval(values: dict, key: str) -> float | None:
    """A diagnostic value as a finite float, None when absent, not a number, NaN or inf (the
    report must stay valid JSON)."""
    try:
        return _f(float(values[key]))
    except (KeyError, ValueError):
        return None


def burns_from(data: RunData) -> list[dict]:
    """Every burn decision with its executed realisation. Falls back on the non-zero thruster
    commands (reason 'unknown') when the bag has no controller burn statuses."""
    decided = [s for s in data.statuses if s.name == NODE_CONTROLLER and s.message == DiagMessage.BURN]
    executed = [s for s in data.statuses if s.name == NODE_ENV and s.message == DiagMessage.BURN_EXECUTED]
    allocs = [s for s in data.statuses if s.name == NODE_ALLOCATOR and s.message == DiagMessage.ALLOCATION]
    burns: list[dict[str, Any]] = []
    if decided:
        for s in decided:
            reason = s.values.get('reason', 'unknown')
            burns.append({'t_s': s.t_ns / NS, 'reason': REASON_NAMES.get(reason, reason),
                          'lateral_dv_mps': _fval(s.values, 'lateral_dv_mps'),
                          'longitudinal_dv_mps': _fval(s.values, 'longitudinal_dv_mps'),
                          'radius_m': _fval(s.values, 'radius_m'),
                          'planned_drift_s': _fval(s.values, 'planned_drift_s')})
    else:
        on = np.any(data.thr > 0, axis=1) if len(data.thr) else np.zeros(0, bool)
        for t in data.thr_t[on]:
            burns.append({'t_s': t / NS, 'reason': 'unknown', 'lateral_dv_mps': None,
                          'longitudinal_dv_mps': None, 'radius_m': None, 'planned_drift_s': None})
    # Match realisations and allocations in order: burn i takes the first one at or after its
    # decision, provided it starts before the next decision + EXEC_SLACK_S (the environment
    # executes one command-to-thrust delay, 1 s ± jitter, after the decision).
    nexts = [b['t_s'] for b in burns[1:]] + [math.inf]
    ei = ai = 0
    for b, t_next in zip(burns, nexts):
        b.update(executed_start_s=None, realised_dv_mps=None, propellant_kg=None,
                 expected_propellant_kg=None)
        while ei < len(executed) and _exec_start(executed[ei]) < b['t_s']:
            ei += 1
        if ei < len(executed) and _exec_start(executed[ei]) < t_next + EXEC_SLACK_S:
            v = executed[ei].values
            dv = [_fval(v, f'delta_v_{c}_mps') for c in 'xyz']
            b['executed_start_s'] = _exec_start(executed[ei])
            b['realised_dv_mps'] = dv if None not in dv else None
            b['propellant_kg'] = _fval(v, 'propellant_kg')
            ei += 1
        while ai < len(allocs) and allocs[ai].t_ns / NS < b['t_s']:
            ai += 1
        if ai < len(allocs) and allocs[ai].t_ns / NS < t_next:
            b['expected_propellant_kg'] = _fval(allocs[ai].values, 'propellant_kg')
            ai += 1
    # Thruster on-times of each burn: the thruster command of the same tick.
    if len(data.thr_t):
        for b in burns:
            j = int(np.argmin(np.abs(data.thr_t / NS - b['t_s'])))
            row = data.thr[j]
            b['on_times_s'] = [float(x) for x in row]
            b['total_on_time_s'] = float(row[row > 0].sum())
    return burns


def _exec_start(s: Status) -> float:
    start = _fval(s.values, 'start_s')
    return start if start is not None else s.t_ns / NS


def drift_times(burns: list[dict]) -> dict:
    """Intervals between consecutive burn decisions, classified by their start and end burns."""
    drifts = classify_drifts([b['t_s'] for b in burns], [b['reason'] == 'correction' for b in burns])
    d, start_corr, end_corr = drifts.duration_s, drifts.started_by_correction, drifts.ended_by_correction
    return {
        'all': _stats(d),
        'after_nominal': _stats(d[~start_corr]),
        'after_correction': _stats(d[start_corr]),
        'ended_by_nominal': _stats(d[~end_corr]),
        'ended_by_correction': _stats(d[end_corr]),
        'values_s': [float(x) for x in d],
        'ended_by_correction_flags': [bool(x) for x in end_corr],
        'started_by_correction_flags': [bool(x) for x in start_corr],
    }


# Numbers in diagnostic texts ("innovation gate (NIS 12.3)") would make every status its own
# kind: counts group by the text with each number replaced by '#'.
_NUMBER = re.compile(r'[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?')


def diagnostics_summary(data: RunData) -> dict:
    """Rejected measurements per topic and reason, and WARN/ERROR/STALE statuses per kind."""
    rejected: Counter[str] = Counter()
    faults: Counter[str] = Counter()
    levels: Counter[str] = Counter()
    first_seen: dict[str, float] = {}
    for s in data.statuses:
        levels[LEVEL_NAMES.get(s.level, str(s.level))] += 1
        if is_rejection(s.message):
            topic = s.values.get('topic') or s.message[len(DiagMessage.REJECTED) + 1:].split(':')[0]
            reason = s.values.get('reason') or s.message.partition(': ')[2]
            rejected[f'{topic}: {_NUMBER.sub("#", reason)}'] += 1
        elif s.level >= 1:
            key = f'{LEVEL_NAMES.get(s.level, s.level)} {s.name}: {_NUMBER.sub("#", s.message)}'
            faults[key] += 1
            first_seen.setdefault(key, s.t_ns / NS)
    return {
        'status_levels': dict(levels),
        'rejected_total': int(sum(rejected.values())),
        'rejected': dict(sorted(rejected.items())),
        'faults_total': int(sum(faults.values())),
        'faults': [{'status': k, 'count': n, 'first_t_s': first_seen[k]} for k, n in sorted(faults.items())],
        'parameter_changes': [{'t_s': s.t_ns / NS, 'node': s.name, 'key': s.values.get('key'),
                               'old': s.values.get('old'), 'new': s.values.get('new')}
                              for s in data.statuses if s.message == DiagMessage.PARAMETER_SET],
    }


def _input_notes(data: RunData) -> list[str]:
    """What the report must say about its input: a reading warning and the topics missing."""
    notes = [data.warning] if data.warning else []
    missing = [t for t in NEEDED_TOPICS if t not in data.types]
    if missing:
        notes.append(f'not in the bag (their metrics are empty): {", ".join(missing)}')
    return notes


def lateral_metrics(data: RunData, dt: float) -> dict:
    """Largest lateral radius |(x, y)| of the truth, when, and the time spent above each threshold."""
    r = np.hypot(data.truth_pos[:, 0], data.truth_pos[:, 1])
    imax = int(np.nanargmax(r))
    return {'max_m': _f(r[imax]), 'max_at_s': data.truth_t[imax] / NS, 'tick_period_s': dt,
            'time_above_s': {f'{thr:g}': float(np.sum(r > thr) * dt) for thr in RADIUS_THRESHOLDS_M}}


def _setting(key: str, given: float | None, flag: str, summary: dict, run_params: dict) -> tuple[float, str] | None:
    """A run setting with where it came from: the command line, summary.json, the recorder's
    parameters in params.yaml (an interrupted run has those but an incomplete summary)."""
    if given is not None:
        return float(given), flag
    if summary.get(key) is not None:
        return float(summary[key]), f'summary.json {key}'
    if run_params.get(key) is not None:
        return float(run_params[key]), f'params.yaml recorder {key}'
    return None


def longitudinal_metrics(data: RunData, distance: tuple[float, str] | None, notes: list[str]) -> dict:
    """Largest |z − d| and the final error; d guessed from the first true z when unknown."""
    if distance is None:
        d = round(data.truth_pos[0, 2] / DISTANCE_ROUNDING_M) * DISTANCE_ROUNDING_M
        distance = d, f'first true z rounded to {DISTANCE_ROUNDING_M / 1e3:g} km (a guess: pass --distance)'
        notes.append(f'nominal distance guessed as {d:.0f} m; pass --distance for an exact longitudinal error')
    d, d_src = distance
    dz = data.truth_pos[:, 2] - d
    jmax = int(np.nanargmax(np.abs(dz)))
    return {'nominal_distance_m': d, 'distance_source': d_src, 'max_abs_error_m': _f(abs(dz[jmax])),
            'max_at_s': data.truth_t[jmax] / NS, 'final_error_m': _f(dz[-1])}


def burn_count_check(data: RunData, burns: list[dict], notes: list[str]) -> dict:
    """Burn decisions against the non-zero thruster and Δv commands (they must agree)."""
    n_nonzero = int(np.sum(np.any(data.thr > 0, axis=1))) if len(data.thr) else 0
    n_dv = int(np.sum(np.any(data.dv != 0, axis=1))) if len(data.dv) else 0
    n_bad = int(np.sum(~np.all(np.isfinite(data.thr), axis=1))) if len(data.thr) else 0
    check = {'burns': len(burns), 'nonzero_thruster_cmds': n_nonzero, 'nonzero_delta_v_cmds': n_dv,
             'thruster_cmd_messages': len(data.thr), 'nonfinite_thruster_cmds': n_bad,
             'consistent': len(burns) == n_nonzero}
    if not check['consistent']:
        notes.append(f'burn count mismatch: {len(burns)} burn decisions on /diagnostics but '
                     f'{n_nonzero} non-zero /gnc/thruster_cmd messages')
    return check


def drift_metrics(data: RunData, burns: list[dict], radius: tuple[float, str]) -> dict:
    """Drift-time statistics with the ideal 4·√(R/a), a the mean |lateral true acceleration|."""
    R, r_src = radius
    lat_acc = np.hypot(data.acc[:, 0], data.acc[:, 1]) if len(data.acc) else np.zeros(0)
    a_mean = float(np.mean(lat_acc)) if len(lat_acc) else None
    ideal = 4.0 * math.sqrt(R / a_mean) if a_mean else None
    drift = drift_times(burns)
    drift.update(ideal_s=_f(ideal), targeting_radius_m=R, targeting_radius_source=r_src,
                 mean_lateral_accel_mps2=_f(a_mean),
                 mean_over_ideal=_f(drift['all']['mean'] / ideal) if ideal and drift['all']['mean'] else None)
    return drift


def delta_v_metrics(burns: list[dict]) -> dict:
    """Commanded and realised Δv and the propellant, summed over the burns."""
    def tot(key, absolute=False):
        vals = [b[key] for b in burns if b.get(key) is not None]
        return float(np.sum(np.abs(vals) if absolute else vals)) if vals else 0.0

    realised = [np.linalg.norm(b['realised_dv_mps']) for b in burns if b.get('realised_dv_mps')]
    return {'lateral_commanded_mps': tot('lateral_dv_mps'),
            'longitudinal_commanded_mps': tot('longitudinal_dv_mps', absolute=True),
            'realised_total_mps': float(np.sum(realised)) if realised else 0.0,
            'propellant_kg': tot('propellant_kg'),
            'expected_propellant_kg': tot('expected_propellant_kg')}


def verdicts(data: RunData, lateral: dict, longitudinal: dict) -> dict:
    """The requirements over what could be read; `data_complete` says whether that is the whole run."""
    lat_ok = lateral['max_m'] is not None and lateral_met(lateral['max_m'])
    lon_ok = longitudinal['max_abs_error_m'] is not None and longitudinal_met(longitudinal['max_abs_error_m'])
    return {'lateral_within_1m': bool(lat_ok), 'longitudinal_within_250km': bool(lon_ok),
            'requirement_met': bool(lat_ok and lon_ok), 'data_complete': data.warning is None}


def analyze(data: RunData, *, distance_m: float | None = None, targeting_radius_m: float | None = None,
            summary: dict | None = None, run_params: dict | None = None) -> dict:
    """The report as a JSON-able dict. d and R come from `distance_m` / `targeting_radius_m`,
    else the run's summary.json (`summary`), else the recorder's parameters in the run's
    params.yaml (`run_params`: an interrupted run has those but an incomplete summary)."""
    summary = summary or {}
    run_params = run_params or {}
    notes = _input_notes(data)
    if len(data.truth_t) == 0:
        raise ValueError('the bag has no /truth/relative messages: nothing to analyse')
    dt = tick_period_s(data.truth_t)
    t0 = data.truth_t[0]
    lateral = lateral_metrics(data, dt)
    longitudinal = longitudinal_metrics(
        data, _setting('formation_distance_m', distance_m, '--distance', summary, run_params), notes)
    radius = (_setting('targeting_radius_m', targeting_radius_m, '--targeting-radius', summary, run_params)
              or (DEFAULT_TARGETING_RADIUS_M, 'default (inner threshold)'))
    burns = burns_from(data)
    report = {
        'bag': {'path': data.bag, 'kind': data.bag_kind, 'warning': data.warning,
                'messages': data.counts, 'types': data.types,
                'start_s': t0 / NS, 'end_s': data.truth_t[-1] / NS,
                'duration_s': (data.truth_t[-1] - t0) / NS + dt, 'ticks': len(data.truth_t)},
        'verdicts': verdicts(data, lateral, longitudinal),
        'lateral_radius': lateral,
        'longitudinal': longitudinal,
        'burn_count_check': burn_count_check(data, burns, notes),
        'burns_summary': {'burns': len(burns), 'nominal': sum(b['reason'] == 'nominal' for b in burns),
                          'correction': sum(b['reason'] == 'correction' for b in burns)},
        'delta_v': delta_v_metrics(burns),
        'drift_times': drift_metrics(data, burns, radius),
        'estimation_error': estimation_errors(data)[0],
        'diagnostics': diagnostics_summary(data),
        'burns': burns,
        'notes': notes,
    }
    if summary:
        report['summary_check'] = _summary_check(summary, report)
    return report


def _summary_check(summary: dict, report: dict) -> dict:
    """Compare the run's own summary.json with what the bag says (flags disagreements). Floats
    agree within 1e-3 relative (1e-3 absolute near zero); missing/NaN on both sides agrees."""
    pairs = {'max_lateral_m': report['lateral_radius']['max_m'],
             'max_abs_longitudinal_m': report['longitudinal']['max_abs_error_m'],
             'burns': report['burns_summary']['burns'],
             'correction_burns': report['burns_summary']['correction'],
             'mean_drift_s': report['drift_times']['all']['mean'],
             'ideal_drift_s': report['drift_times']['ideal_s'],
             'requirement_met': report['verdicts']['requirement_met']}
    out = {}
    for key, ours in pairs.items():
        if key not in summary:
            continue
        theirs = summary[key]
        if isinstance(theirs, float) and not math.isfinite(theirs):
            theirs = None
        if ours is None or theirs is None:
            same = ours is None and theirs is None
        elif isinstance(ours, float):
            same = abs(float(theirs) - ours) <= 1e-3 * max(1.0, abs(ours))
        else:
            same = theirs == ours
        out[key] = {'summary': theirs, 'bag': ours, 'agree': bool(same)}
    return out


# ----------------------------------------------------------------------------- output

def _fmt(x, spec='.4g') -> str:
    return '–' if x is None else format(x, spec)


def _ok(x) -> str:
    return 'PASS' if x else 'FAIL'


def _md_requirements(report: dict) -> list[str]:
    """Title, notes, the requirement verdicts and the time above each radius."""
    b, v, lat, lon = report['bag'], report['verdicts'], report['lateral_radius'], report['longitudinal']
    lines = [f'# Formation run report: `{b["path"]}`', '',
             f'{b["ticks"]} ticks, {b["duration_s"]:.0f} s of sim time ({b["kind"]} bag).', '']
    if report['notes']:
        lines += ['**Notes**', ''] + [f'- {n}' for n in report['notes']] + ['']
    lines += ['## Requirements', '', '| requirement | value | verdict |', '|---|---|---|',
              f'| lateral radius ≤ 1 m | max {_fmt(lat["max_m"])} m at t = {lat["max_at_s"]:.0f} s | {_ok(v["lateral_within_1m"])} |',
              f'| \\|z − d\\| ≤ 250 km | max {_fmt(lon["max_abs_error_m"] / 1e3 if lon["max_abs_error_m"] is not None else None)} km '
              f'at t = {lon["max_at_s"]:.0f} s | {_ok(v["longitudinal_within_250km"])} |',
              f'| overall | | {_ok(v["requirement_met"])} |', '',
              *([] if v['data_complete'] else ['**Damaged bag: the verdicts cover only the readable part (see the notes).**', '']),
              f'Nominal distance d = {lon["nominal_distance_m"]:.0f} m ({lon["distance_source"]}).', '',
              '## Lateral radius', '', '| threshold | time above (s) |', '|---|---|']
    lines += [f'| {k} m | {t:.0f} |' for k, t in lat['time_above_s'].items()]
    return lines


def _md_burns(report: dict) -> list[str]:
    """Burn counts, Δv, and one row per burn."""
    dv, bc = report['delta_v'], report['burn_count_check']
    lines = ['', '## Burns', '',
             f'{report["burns_summary"]["burns"]} burns ({report["burns_summary"]["nominal"]} nominal, '
             f'{report["burns_summary"]["correction"]} correction); non-zero thruster commands: '
             f'{bc["nonzero_thruster_cmds"]} ({"consistent" if bc["consistent"] else "MISMATCH"}).', '',
             f'Δv: lateral {dv["lateral_commanded_mps"]:.4g} m/s, longitudinal {dv["longitudinal_commanded_mps"]:.4g} m/s '
             f'(commanded); realised {dv["realised_total_mps"]:.4g} m/s; propellant {dv["propellant_kg"]:.4g} kg.', '',
             '| # | t (s) | reason | lateral Δv (mm/s) | longitudinal Δv (mm/s) | radius (m) | propellant (g) |',
             '|---|---|---|---|---|---|---|']
    for i, burn in enumerate(report['burns'], 1):
        lines.append(f'| {i} | {burn["t_s"]:.0f} | {burn["reason"]} | '
                     f'{_fmt(burn["lateral_dv_mps"] * 1e3 if burn["lateral_dv_mps"] is not None else None)} | '
                     f'{_fmt(burn["longitudinal_dv_mps"] * 1e3 if burn["longitudinal_dv_mps"] is not None else None)} | '
                     f'{_fmt(burn["radius_m"])} | '
                     f'{_fmt(burn["propellant_kg"] * 1e3 if burn["propellant_kg"] is not None else None)} |')
    return lines


def _md_drifts(dr: dict) -> list[str]:
    """Drift-time statistics against the ideal."""
    lines = ['', '## Drift times between burns', '',
             f'Ideal 4·√(R/a) = {_fmt(dr["ideal_s"], ".0f")} s (R = {dr["targeting_radius_m"]} m, '
             f'{dr["targeting_radius_source"]}; a = mean |lateral accel| = {_fmt(dr["mean_lateral_accel_mps2"])} m/s²); '
             f'mean / ideal = {_fmt(dr["mean_over_ideal"], ".3f")}.', '',
             '| drifts | count | mean (s) | min (s) | max (s) |', '|---|---|---|---|---|']
    for key in ('all', 'after_nominal', 'after_correction', 'ended_by_nominal', 'ended_by_correction'):
        s = dr[key]
        lines.append(f'| {key.replace("_", " ")} | {s["count"]} | {_fmt(s["mean"], ".0f")} | '
                     f'{_fmt(s["min"], ".0f")} | {_fmt(s["max"], ".0f")} |')
    return lines


def _md_estimation(errors: dict) -> list[str]:
    """Estimation error per quantity and axis."""
    lines = ['', '## Estimation error (estimate − truth)', '',
             '| quantity | axis | max \\|err\\| | rms | median 3σ | within 3σ |', '|---|---|---|---|---|---|']
    for key, blk in errors.items():
        if blk is None:
            lines.append(f'| {key} | – | no data | | | |')
            continue
        for axis in 'xyz':
            a = blk[axis]
            lines.append(f'| {key} | {axis} | {_fmt(a["max_abs"])} | {_fmt(a["rms"])} | {_fmt(a["median_3sigma"])} | '
                         f'{_fmt(a["fraction_within_3sigma"] * 100 if a["fraction_within_3sigma"] is not None else None, ".1f")} % |')
    return lines


def _md_diagnostics(d: dict) -> list[str]:
    """Status levels, rejections and faults."""
    lines = ['', '## Diagnostics', '', f'Status levels: {d["status_levels"]}.', '',
             f'Rejected measurements: {d["rejected_total"]}.']
    lines += [f'- {k}: {n}' for k, n in d['rejected'].items()]
    lines += ['', f'Faults (WARN/ERROR other than rejections): {d["faults_total"]}.']
    lines += [f'- {f["status"]}: {f["count"]} (first at t = {f["first_t_s"]:.0f} s)' for f in d['faults']]
    lines += ['', f'Parameter changes in flight: {len(d["parameter_changes"])}.']
    lines += [f'- t = {c["t_s"]:.0f} s {c["node"]}.{c["key"]}: {c["old"]} → {c["new"]}' for c in d['parameter_changes']]
    return lines


def _md_summary_check(check: dict) -> list[str]:
    """summary.json against the bag, key by key."""
    def cell(x):
        return _fmt(x, '.6g') if isinstance(x, float) else x
    return ['', '## summary.json vs bag', '', '| key | summary | bag | agree |', '|---|---|---|---|'] + [
        f'| {k} | {cell(c["summary"])} | {cell(c["bag"])} | {"yes" if c["agree"] else "**NO**"} |'
        for k, c in check.items()]


def render_markdown(report: dict, plots: list[str]) -> str:
    """A person-readable summary of the report (the JSON has everything)."""
    lines = (_md_requirements(report) + _md_burns(report) + _md_drifts(report['drift_times'])
             + _md_estimation(report['estimation_error']) + _md_diagnostics(report['diagnostics']))
    if 'summary_check' in report:
        lines += _md_summary_check(report['summary_check'])
    if plots:
        lines += ['', '## Plots', ''] + [f'![{Path(p).stem}]({Path(p).name})' for p in plots]
    return '\n'.join(lines) + '\n'


def find_run_params(bag_path: str | Path) -> dict:
    """The recorder's parameters (`/**` then `recorder`) from RUN_DIR/params.yaml, or {}."""
    p = Path(bag_path)
    base = p if p.is_dir() else p.parent
    for cand in (base.parent / 'params.yaml', base / 'params.yaml'):
        if cand.is_file():
            try:
                doc = yaml.safe_load(cand.read_text()) or {}
            except (OSError, yaml.YAMLError):
                return {}
            out = {}
            for section in ('/**', NODE_RECORDER):
                params = (doc.get(section) or {}).get('ros__parameters') or {}
                out.update({k: v for k, v in params.items() if not isinstance(v, dict)})
            return out
    return {}


def find_summary(bag_path: str | Path) -> dict | None:
    """The run's summary.json: next to the bag directory (RUN_DIR/summary.json) or inside it."""
    p = Path(bag_path)
    base = p if p.is_dir() else p.parent
    for cand in (base.parent / 'summary.json', base / 'summary.json'):
        if cand.is_file():
            try:
                return jsonio.loads(cand.read_text())
            except (OSError, ValueError):
                return None
    return None


def run(bag_path: str | Path, out_dir: str | Path, *, distance_m: float | None = None,
        targeting_radius_m: float | None = None, plots: bool = True) -> dict:
    """Analyse `bag_path` into `out_dir` (report.json, report.md and the PNGs). Raises BagError
    for an unreadable bag and ValueError for a bag without the truth."""
    out = Path(out_dir)
    data = load(bag_path)
    report = analyze(data, distance_m=distance_m, targeting_radius_m=targeting_radius_m,
                     summary=find_summary(bag_path), run_params=find_run_params(bag_path))
    out.mkdir(parents=True, exist_ok=True)     # only once there is something to write
    pngs = []
    if plots:
        # Imported only when plotting: matplotlib costs more start-up time than the analysis.
        from starshade_sim.bag.plots import make_plots  # noqa: PLC0415
        pngs = make_plots(data, report, out)
    report['plots'] = [Path(p).name for p in pngs]
    jsonio.write_json(out / 'report.json', report, indent=1)
    (out / 'report.md').write_text(render_markdown(report, pngs))
    return report


def main(argv: list[str] | None = None) -> int:
    """Command line of scripts/analyze_bag.py (see its docstring)."""
    ap = argparse.ArgumentParser(prog='analyze_bag.py', description='Analyse a formation run bag.')
    ap.add_argument('bag', help='rosbag2 directory (mcap or sqlite3), or a .mcap / .db3 file')
    ap.add_argument('--out', required=True, help='output directory for report.json, report.md, PNGs')
    ap.add_argument('--distance', type=float, default=None,
                    help='nominal telescope–starshade distance d (m); default: formation_distance_m of the '
                         "run's summary.json, else of its params.yaml, else the first true z rounded to 100 km")
    ap.add_argument('--targeting-radius', type=float, default=None,
                    help="R of the ideal drift 4√(R/a) (m); default: targeting_radius_m of the run's summary.json, "
                         'else of its params.yaml, else 0.7')
    ap.add_argument('--no-plots', action='store_true', help='skip the PNG figures')
    args = ap.parse_args(argv)
    for flag, value in (('--distance', args.distance), ('--targeting-radius', args.targeting_radius)):
        if value is not None and not (math.isfinite(value) and value > 0.0):
            print(f'analyze_bag: error: {flag} {value}: must be a positive number of metres', file=sys.stderr)
            return 2
    if Path(args.out).exists() and not Path(args.out).is_dir():
        print(f'analyze_bag: error: --out {args.out}: exists and is not a directory', file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        report = run(args.bag, args.out, distance_m=args.distance,
                     targeting_radius_m=args.targeting_radius, plots=not args.no_plots)
    except (BagError, ValueError, OSError) as exc:
        print(f'analyze_bag: error: {exc}', file=sys.stderr)
        return 1
    if report['bag']['warning']:
        print(f'analyze_bag: warning: {report["bag"]["warning"]}', file=sys.stderr)
    v, lat, lon = report['verdicts'], report['lateral_radius'], report['longitudinal']
    dr = report['drift_times']
    print(f'{report["bag"]["ticks"]} ticks; max lateral {lat["max_m"]:.4f} m; max |z−d| '
          f'{lon["max_abs_error_m"] / 1e3:.3f} km; burns {report["burns_summary"]["burns"]} '
          f'({report["burns_summary"]["correction"]} correction); mean drift {_fmt(dr["all"]["mean"], ".0f")} s '
          f'vs ideal {_fmt(dr["ideal_s"], ".0f")} s; requirement {"met" if v["requirement_met"] else "NOT met"}'
          f'{"" if v["data_complete"] else " (on the readable part of a damaged bag)"}')
    for note in report['notes']:
        if note != report['bag']['warning']:
            print(f'note: {note}')
    print(f'report: {Path(args.out) / "report.md"} ({time.perf_counter() - t0:.1f} s)')
    return 0


if __name__ == "__main__":     # python -m starshade_sim.bag.analysis (the docker image has no scripts/ venv)
    sys.exit(main())
