"""Offline GNC re-run: the estimator (and the controller's decisions) over a bag's recorded
measurements, without the environment — the way to test a filter change against a past run.

Inputs per tick k (t_k = the recorded /gnc/estimate stamps):
- /sensors/shear and /sensors/range messages recorded at tick k. The recorder logs every message
  at the sim time of the latest /clock, so the bag log time is the tick; "no sample" markers
  (covariance[0] = −1) and messages in a frame other than `formation` are skipped, as the
  estimator node does;
- the /gnc/delta_v_cmd stamped t_{k−1} (the node pairs the previous tick's command by stamp).
Several samples of one sensor in a tick (late ones) are processed first without the burn, exactly
like `starshade_gnc.nodes.EstimatorNode`.

Start: by default the filter is restored from the first recorded estimate (`Estimator.restore`)
and stepped from the second tick. The published estimate has no cross-covariances between
position, velocity and acceleration, so the re-run differs from the recording at first and
converges; differences are reported over all ticks and over the second half. With
`from_start=True` the filter starts from its parameters (the run's resolved params.yaml holds the
per-run initial estimate) at the first tick: with the run's own parameters it must reproduce the
recording to rounding, which makes this mode a determinism check as well.

The controller is run twice: on the recorded estimates (must reproduce the recorded commands)
and on the re-run estimates (the decisions a changed filter would have led to, open loop).
"""
from __future__ import annotations

import argparse
import ast
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from starshade_gnc.config import CONTROLLER_PARAMS, ESTIMATOR_PARAMS, ControllerConfig, EstimatorConfig
from starshade_gnc.deadband import DeadbandController
from starshade_gnc.estimator import Estimator
from starshade_msgs_py import jsonio
from starshade_msgs_py.decode import (
    delta_v_from_msg,
    diagnostics_from_msg,
    estimate_from_msgs,
    measurement_frame_ok,
    published_estimate,
    range_from_msg,
    shear_from_msg,
    stamp_ns,
)
from starshade_msgs_py.diagnostics import DiagMessage, is_heartbeat, is_rejection
from starshade_msgs_py.live import LiveParameters
from starshade_msgs_py.params import COMMON_PARAMS, ParameterError, flatten, validate
from starshade_msgs_py.stamps import NS_PER_S as NS
from starshade_msgs_py.stamps import to_sim_ns
from starshade_msgs_py.topics import NODE_CONTROLLER, NODE_ESTIMATOR
from starshade_msgs_py.types import DeltaVCommand, RangeMeasurement, ShearMeasurement, StateEstimate
from starshade_sim.bag.reader import BagError, open_bag

TOPICS = ('/sensors/shear', '/sensors/range', '/gnc/delta_v_cmd', '/gnc/estimate', '/gnc/accel_estimate', '/diagnostics')


# ----------------------------------------------------------------------------- parameters

def node_params(params_file: Path | None, node: str, specs) -> dict:
    """The raw parameters of `node` from a ROS params file (`/**` then the node's own section),
    restricted to the keys of `specs` (the file also holds the node shells' parameters)."""
    if params_file is None:
        return {}
    doc = yaml.safe_load(Path(params_file).read_text()) or {}
    raw = {}
    for section in ('/**', node, f'/{node}'):
        raw.update(flatten((doc.get(section) or {}).get('ros__parameters') or {}))
    known = {s.name for s in (*COMMON_PARAMS, *specs)}
    return {k: v for k, v in raw.items() if k in known}


def find_params(bag_path: Path) -> Path | None:
    """RUN_DIR/params.yaml next to RUN_DIR/bag (written by the orchestrator)."""
    p = Path(bag_path)
    base = p if p.is_dir() else p.parent
    cand = base.parent / 'params.yaml'
    return cand if cand.is_file() else None


# ----------------------------------------------------------------------------- the re-run

@dataclass
class Recorded:
    """What the re-run needs from a bag, by tick."""
    ticks: list[int]
    shear: dict[int, list[ShearMeasurement]] = field(default_factory=dict)     # tick ns → converted samples
    range: dict[int, list[RangeMeasurement]] = field(default_factory=dict)
    commands: dict[int, DeltaVCommand] = field(default_factory=dict)  # stamp ns
    estimates: dict[int, StateEstimate] = field(default_factory=dict)  # stamp ns
    skipped_frame: int = 0
    warning: str | None = None
    # live parameter sets recorded on /diagnostics: node → tick ns → {key: new value}
    parameter_changes: dict[str, dict[int, dict[str, Any]]] = field(default_factory=dict)


def load_recorded(bag_path) -> Recorded:
    """Deserialise what the re-run needs; raises BagError (unreadable) or ValueError (no estimates)."""
    shear: dict[int, list[ShearMeasurement]] = {}
    rng: dict[int, list[RangeMeasurement]] = {}
    cmds: dict[int, DeltaVCommand] = {}
    odoms: dict[int, Any] = {}
    accels: dict[int, Any] = {}
    changes: dict[str, dict[int, dict[str, Any]]] = {}
    skipped = undecodable = 0
    with open_bag(bag_path) as bag:
        epoch = bag.epoch_ns        # everything below in sim time, as the nodes see it
        read = {t: 0 for t in TOPICS}
        for m in bag.messages(TOPICS):
            read[m.topic] = read.get(m.topic, 0) + 1
            try:
                msg = bag.deserialize(m.data, m.msgtype)
            except Exception:      # damaged payload: leave it out, as analysis does
                undecodable += 1
                continue
            if m.topic in ('/sensors/shear', '/sensors/range'):
                if not measurement_frame_ok(msg):
                    skipped += 1
                    continue
                if m.topic == '/sensors/shear':
                    if (s := shear_from_msg(msg, epoch)) is not None:
                        shear.setdefault(to_sim_ns(m.log_ns, epoch), []).append(s)
                elif (r := range_from_msg(msg, epoch)) is not None:
                    rng.setdefault(to_sim_ns(m.log_ns, epoch), []).append(r)
            elif m.topic == '/gnc/delta_v_cmd':
                c = delta_v_from_msg(msg, epoch)
                cmds[c.stamp_ns] = c
            elif m.topic == '/gnc/estimate':
                odoms[stamp_ns(msg, epoch)] = msg
            elif m.topic == '/diagnostics':
                for status in diagnostics_from_msg(msg, epoch):
                    if status.message == DiagMessage.PARAMETER_SET and not is_heartbeat(status.values):
                        by_tick = changes.setdefault(status.name, {}).setdefault(status.stamp_ns, {})
                        by_tick[status.values['key']] = ast.literal_eval(status.values['new'])
            else:
                accels[stamp_ns(msg, epoch)] = msg
        bag.check_counts(read)
        if undecodable:
            bag.add_warning(f'{undecodable} undecodable (damaged) messages left out')
        warning = bag.warning
    if not odoms:
        raise ValueError('the bag has no /gnc/estimate messages: nothing to compare with')
    ticks = sorted(odoms)
    estimates = {t: estimate_from_msgs(odoms[t], accels.get(t), epoch) for t in ticks}
    # Recovered bags come in file order: keep each tick's samples in time-tag order.
    for d in (shear, rng):
        for v in d.values():
            v.sort(key=lambda s: s.stamp_ns)
    return Recorded(ticks, shear, rng, cmds, estimates, skipped, warning, changes)


def rerun(rec: Recorded, estimator_raw: dict, controller_raw: dict | None = None, *,
          from_start: bool = False) -> dict:
    """Run the estimator (and controller) over `rec`; the comparison report as a dict."""
    est_params = validate(ESTIMATOR_PARAMS, estimator_raw)
    est = Estimator(EstimatorConfig.from_params(est_params))
    est_live = _Replay(rec, NODE_ESTIMATOR, ESTIMATOR_PARAMS, est_params, EstimatorConfig.from_params)
    ticks = rec.ticks
    if not from_start:
        est.restore(rec.estimates[ticks[0]])
        ticks = ticks[1:]
    produced: dict[int, StateEstimate] = {}
    rejected: dict[str, int] = {}
    for t in ticks:
        est_live.apply(est, t)
        shears = list(rec.shear.get(t, []))
        ranges = list(rec.range.get(t, []))
        command = rec.commands.get(t - NS)
        diags = []
        while len(shears) > 1 or len(ranges) > 1:   # late samples first, as the node does
            late = est.step(t, shears.pop(0) if len(shears) > 1 else None,
                            ranges.pop(0) if len(ranges) > 1 else None, None)
            diags += late.diagnostics
        step = est.step(t, shears[0] if shears else None, ranges[0] if ranges else None, command)
        diags += step.diagnostics
        produced[t] = step.estimate
        for g in diags:
            if is_rejection(g.message):
                key = f'{g.values.get("topic")}: {g.values.get("reason")}'
                rejected[key] = rejected.get(key, 0) + 1

    report = {'mode': 'from parameters at the first tick' if from_start else 'restored from the first recorded estimate',
              'ticks_compared': len(produced), 'rejected_in_rerun': dict(sorted(rejected.items())),
              'estimate_difference': _differences(produced, rec.estimates)}
    report['parameter_changes_replayed'] = {node: len(c) for node, c in rec.parameter_changes.items()
                                            if node in (NODE_ESTIMATOR, NODE_CONTROLLER)}
    if controller_raw is not None:
        ctl_params = validate(CONTROLLER_PARAMS, controller_raw)

        for key, estimates in (('controller_on_recorded_estimates', [rec.estimates[t] for t in rec.ticks]),
                               ('controller_on_rerun_estimates', [published_estimate(produced[t]) for t in ticks])):
            report[key] = _controller_compare(
                DeadbandController(ControllerConfig.from_params(ctl_params)),
                _Replay(rec, NODE_CONTROLLER, CONTROLLER_PARAMS, ctl_params, ControllerConfig.from_params),
                estimates, rec.commands)
    return report


class _Replay:
    """The live parameter sets a node made during the recorded run, put in force at the same
    ticks in the re-run (the node's own LiveParameters logic); keys of the node shell, which the
    re-run does not model, are left out."""

    def __init__(self, rec: Recorded, node: str, specs, params: dict, make_config):
        names = {s.name for s in specs}
        self.changes = {t: {k: v for k, v in c.items() if k in names}
                        for t, c in rec.parameter_changes.get(node, {}).items()}
        self.live = LiveParameters(node, specs, params, make_config)

    def apply(self, core, t_ns: int) -> None:
        """Before the core's step at tick `t_ns`."""
        updates = self.changes.get(t_ns)
        if updates:
            reason = self.live.propose(updates)
            if reason is not None:
                raise ValueError(f'recorded parameter set refused in the re-run: {reason}')
        config, _ = self.live.apply(t_ns)
        if config is not None:
            core.config = config


def _differences(produced: dict, recorded: dict) -> dict:
    """Re-run − recorded per quantity and axis: max |·| and rms, all ticks and second half."""
    common = sorted(set(produced) & set(recorded))
    out: dict[str, Any] = {}
    if not common:
        return out
    half = len(common) // 2
    for name, attr in (('position_m', 'position'), ('velocity_mps', 'velocity'),
                       ('acceleration_mps2', 'acceleration')):
        d = np.array([getattr(produced[t], attr) - getattr(recorded[t], attr) for t in common])
        out[name] = {axis: {'max_abs': float(np.max(np.abs(d[:, i]))),
                            'rms': float(np.sqrt(np.mean(d[:, i] ** 2))),
                            'max_abs_second_half': float(np.max(np.abs(d[half:, i])))}
                     for i, axis in enumerate('xyz')}
    # The filter's own uncertainty, to judge the differences: ratio of 1σ position (re-run/recorded).
    s_new = np.array([np.sqrt(np.diag(produced[t].covariance)[:3]) for t in common])
    s_old = np.array([np.sqrt(np.diag(recorded[t].covariance)[:3]) for t in common])
    with np.errstate(divide='ignore', invalid='ignore'):
        ratio = np.where(s_old > 0, s_new / s_old, np.nan)
    out['position_sigma_ratio_final'] = [float(x) for x in ratio[-1]]
    return out


def _controller_compare(ctrl, replay: _Replay, estimates: list, recorded_cmds: dict) -> dict:
    """Step the controller over `estimates` and compare its burns with the recorded commands."""
    burns, agree, dv_diff = [], 0, 0.0
    for e in estimates:
        replay.apply(ctrl, e.stamp_ns)
        step = ctrl.step(e)
        cmd = step.command
        rec = recorded_cmds.get(e.stamp_ns)
        rec_burn = rec is not None and bool(np.any(rec.delta_v != 0))
        if cmd.is_burn:
            burns.append({'t_s': e.stamp_ns / NS, 'reason': step.reason.name.lower(),
                          'dv_mps': [float(x) for x in cmd.delta_v]})
        if rec is not None:
            agree += int(cmd.is_burn == rec_burn)
            if cmd.is_burn and rec_burn:
                dv_diff = max(dv_diff, float(np.max(np.abs(cmd.delta_v - rec.delta_v))))
    recorded_burns = sum(bool(np.any(c.delta_v != 0)) for c in recorded_cmds.values())
    return {'burns': len(burns), 'recorded_burns': int(recorded_burns),
            'ticks_with_same_decision': agree, 'ticks': len(estimates),
            'max_dv_difference_mps': dv_diff, 'burn_list': burns}


def render_markdown(rep: dict) -> str:
    """The report as Markdown."""
    lines = ['# Offline GNC re-run', '', f'Mode: {rep["mode"]}; {rep["ticks_compared"]} ticks; '
             f'parameters: {rep.get("params_file") or "defaults"}.', '',
             '| quantity | axis | max \\|re-run − recorded\\| | rms | max, second half |', '|---|---|---|---|---|']
    for q, blk in rep['estimate_difference'].items():
        if not isinstance(blk, dict):
            continue
        for axis, s in blk.items():
            lines.append(f'| {q} | {axis} | {s["max_abs"]:.3g} | {s["rms"]:.3g} | {s["max_abs_second_half"]:.3g} |')
    lines += ['', f'Rejections in the re-run: {rep["rejected_in_rerun"] or "none"}.']
    for key, title in (('controller_on_recorded_estimates', 'Controller on the recorded estimates'),
                       ('controller_on_rerun_estimates', 'Controller on the re-run estimates')):
        if key in rep:
            c = rep[key]
            lines += ['', f'{title}: {c["burns"]} burns (recorded {c["recorded_burns"]}), same decision on '
                          f'{c["ticks_with_same_decision"]} of {c["ticks"]} ticks, max Δv difference '
                          f'{c["max_dv_difference_mps"]:.3g} m/s.']
    return '\n'.join(lines) + '\n'


def run(bag_path, out_dir=None, *, params_file=None, from_start: bool = False) -> dict:
    """Load, re-run, compare; writes OUT/offline.json and OUT/offline.md when out_dir is given."""
    params_file = Path(params_file) if params_file else find_params(Path(bag_path))
    rec = load_recorded(bag_path)
    rep = rerun(rec, node_params(params_file, NODE_ESTIMATOR, ESTIMATOR_PARAMS),
                node_params(params_file, NODE_CONTROLLER, CONTROLLER_PARAMS), from_start=from_start)
    rep['params_file'] = str(params_file) if params_file else None
    rep['bag_warning'] = rec.warning
    rep['skipped_wrong_frame'] = rec.skipped_frame
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        jsonio.write_json(out / 'offline.json', rep, indent=1)
        (out / 'offline.md').write_text(render_markdown(rep))
    return rep


def main(argv: list[str] | None = None) -> int:
    """Command line of scripts/rerun_gnc.py."""
    ap = argparse.ArgumentParser(prog='rerun_gnc.py', description='Re-run the estimator and controller over a bag.')
    ap.add_argument('bag')
    ap.add_argument('--out', default=None, help='write offline.json and offline.md here')
    ap.add_argument('--params', default=None,
                    help='ROS params file for the estimator/controller (default: RUN_DIR/params.yaml next to the bag, '
                         'else the defaults)')
    ap.add_argument('--from-start', action='store_true',
                    help='start from the parameters (initial estimate) at the first tick instead of restoring '
                         'the first recorded estimate')
    a = ap.parse_args(argv)
    if a.params is not None:    # a bad parameter file is bad input (2), checked before the bag is read
        try:
            validate(ESTIMATOR_PARAMS, node_params(Path(a.params), NODE_ESTIMATOR, ESTIMATOR_PARAMS))
            validate(CONTROLLER_PARAMS, node_params(Path(a.params), NODE_CONTROLLER, CONTROLLER_PARAMS))
        except (ValueError, OSError, ParameterError, yaml.YAMLError) as exc:
            one_line = ' '.join(str(exc).split())     # YAML errors span several lines
            print(f'rerun_gnc: error: --params {a.params}: {one_line}', file=sys.stderr)
            return 2
    try:
        rep = run(a.bag, a.out, params_file=a.params, from_start=a.from_start)
    except (BagError, ValueError, OSError, ParameterError, yaml.YAMLError) as exc:
        print(f'rerun_gnc: error: {exc}', file=sys.stderr)
        return 1
    if rep['bag_warning']:
        print(f'rerun_gnc: warning: {rep["bag_warning"]}', file=sys.stderr)
    sys.stdout.write(render_markdown(rep))
    return 0


if __name__ == '__main__':     # python -m starshade_sim.bag.offline (the docker image has no scripts/ venv)
    sys.exit(main())
