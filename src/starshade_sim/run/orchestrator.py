"""`run_formation.py`: validate the scenario, draw the run's dispersions, then run the graph —
every node as its own process over DDS (default), every node in this one process over DDS
(`--composed`), or the same cores in-process — and write
`DIR/params.yaml`, `DIR/bag/`, `DIR/summary.json`.

Exit codes: 0 run completed (every tick ran), 1 run failed (never reached tick 0, stalled, a node
died for good), 2 bad scenario or flags, 3 the ROS domain is in use (another run's nodes, or anyone
publishing or subscribing a topic of the contract),
130 interrupted (SIGINT or SIGTERM). A run that did not complete says why in one line and its
summary has `completed: false`, `requirement_met: false`.
"""
from __future__ import annotations

import argparse
import os
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from starshade_msgs_py.params import ParameterError
from starshade_sim.bag.writer import BagWriter
from starshade_sim.run.composed import ComposedRun
from starshade_sim.run.graph import DomainBusy, GraphRun, Interrupted, StopRequest, recorded_or_listed, unrecorded_ticks
from starshade_sim.run.inprocess import run_inprocess
from starshade_sim.run.scenario import Scenario, ScenarioError, load_scenario, parse_set, write_params_file
from starshade_sim.run.setup import RunSetup, prepare_run
from starshade_sim.run.summary import write_summary

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_DOMAIN_BUSY, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
MAX_SEED = 2 ** 63 - 1      # the seed is an int64 ROS parameter of every node


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser of scripts/run_formation.py."""
    p = argparse.ArgumentParser(prog='run_formation.py', description=__doc__.split('\n\n')[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument('--duration', type=float, default=3600.0, help='sim time to run (s)')
    p.add_argument('--seed', type=int, default=1, help='run seed (dispersions and every random stream)')
    p.add_argument('--scenario', type=Path, default=None, help='scenario file (ROS params YAML); '
                   'default: the packaged worst-case scenario')
    p.add_argument('--out', type=Path, default=None, help='output directory (default runs/<time>-seed<N>)')
    p.add_argument('--realtime', action='store_true', help='pace ticks at 1 Hz of wall time (DDS mode)')
    p.add_argument('--domain-id', type=int, default=None, help='ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID or 0)')
    p.add_argument('--in-process', action='store_true', help='run the same cores without DDS')
    p.add_argument('--composed', action='store_true',
                   help='every node and the recorder in this one process on one executor, over DDS '
                        '(faster; no crash restart)')
    p.add_argument('--no-bag', action='store_true', help='do not write a bag')
    p.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap', help='bag storage')
    p.add_argument('--set', action='append', default=[], metavar='NODE.KEY=VALUE',
                   help='override one scenario parameter (VALUE parsed as YAML, 1e-18 a number), e.g. '
                        'deadband_controller.enabled=false; repeatable')
    p.add_argument('--set-at', action='append', nargs=2, default=[], metavar=('T', 'NODE.KEY=VALUE'),
                   help='set a live parameter at sim time T s (a whole second), e.g. --set-at 600 '
                        'deadband_controller.targeting_radius_m=0.5; repeatable; same tick in both modes')
    p.add_argument('--foxglove', type=int, nargs='?', const=8765, default=None, metavar='PORT',
                   help='serve every topic live to Foxglove on ws://localhost:PORT from the recorder (DDS mode; '
                        'default 8765; 0: any free port, named in the recorder\'s log)')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    return p


def _parse_set_at(t: str, item: str) -> tuple[float, str, str, Any]:
    try:
        t_s = float(t)
    except ValueError:
        raise ScenarioError(f'--set-at {t} {item}: T must be a time in seconds') from None
    return (t_s, *parse_set(item))


def _apply_sets(scenario: Scenario, sets: list[str]) -> Scenario:
    """All --set overrides applied together, then the scenario validated once (order-free)."""
    return scenario.with_overrides([parse_set(item) for item in sets])


def main(argv: list[str] | None = None) -> int:
    """Command line entry point; returns the exit code."""
    args = build_parser().parse_args(argv)
    if not 1 <= args.duration <= 30 * 86400:     # also refuses nan
        print(f'error: --duration {args.duration}: must be between 1 s and 30 days', file=sys.stderr)
        return EXIT_USAGE
    if not 0 <= args.seed <= MAX_SEED:
        print(f'error: --seed {args.seed}: must be 0..{MAX_SEED}', file=sys.stderr)
        return EXIT_USAGE
    if args.foxglove is not None and args.in_process:
        print('error: --foxglove serves a live DDS graph; it cannot be combined with --in-process', file=sys.stderr)
        return EXIT_USAGE
    if args.composed and args.in_process:
        print('error: --composed runs the DDS graph in one process; it cannot be combined with --in-process',
              file=sys.stderr)
        return EXIT_USAGE
    if args.foxglove is not None and not 0 <= args.foxglove <= 65535:
        print(f'error: --foxglove {args.foxglove}: must be a TCP port 0..65535 (0: any free one)', file=sys.stderr)
        return EXIT_USAGE
    if args.foxglove is not None and _port_taken(args.foxglove):
        print(f'error: --foxglove {args.foxglove}: the port is in use; choose another', file=sys.stderr)
        return EXIT_USAGE
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        print(f'error: --domain-id {args.domain_id}: must be 0..232', file=sys.stderr)
        return EXIT_USAGE
    try:
        scenario = _apply_sets(load_scenario(args.scenario), args.set)
        set_at = [_parse_set_at(t, item) for t, item in args.set_at]
        # Every value the run will use, the drawn dispersions included, before anything is written.
        setup = prepare_run(scenario, args.seed, args.duration, set_at)
    except (ScenarioError, ParameterError) as e:
        print(f'error: {e}', file=sys.stderr)
        return EXIT_USAGE
    out = args.out or Path('runs') / f'{time.strftime("%Y%m%d-%H%M%S")}-seed{args.seed}'
    bag_path = None if args.no_bag else out / 'bag'
    if out.exists() and not out.is_dir():
        print(f'error: --out {out}: exists and is not a directory', file=sys.stderr)
        return EXIT_USAGE
    if bag_path is not None and bag_path.exists():
        print(f'error: {bag_path} already exists; choose another --out', file=sys.stderr)
        return EXIT_USAGE
    out.mkdir(parents=True, exist_ok=True)

    if args.in_process:     # a DDS run writes its own, the recorder's parameters included
        write_params_file(out / 'params.yaml', setup.node_params)
    if args.foxglove:
        print(f'Foxglove: ws://localhost:{args.foxglove} (served by the recorder once the graph is up)',
              file=sys.stderr, flush=True)
    progress = None if args.no_progress else _Progress(args.duration)
    completed = interrupted = False
    end_reason = None

    stop = StopRequest()
    previous = {s: signal.signal(s, stop.request) for s in (signal.SIGINT, signal.SIGTERM)}
    # scripts/run_formation.py holds these signals until here; one already pending arrives now
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        if args.in_process:
            try:
                stats = run_inprocess(setup, bag_path, args.storage, progress.update if progress else None,
                                      stop=stop)
                completed = stats['ticks'] == setup.ticks
            except Interrupted as e:     # run_inprocess closed the bag on the way out
                stats, interrupted = e.stats, True
                end_reason = f'interrupted by {e} at sim time {stats.get("ticks", 0)} s'
        else:
            domain = args.domain_id if args.domain_id is not None else int(os.environ.get('ROS_DOMAIN_ID', '0'))
            run_class = ComposedRun if args.composed else GraphRun
            graph = run_class(setup, out, bag_path, args.storage, args.realtime, domain, foxglove_port=args.foxglove)
            stats, completed, interrupted = graph.run(progress, stop)
            end_reason = graph.end_reason
    except DomainBusy as e:
        print(f'error: {e}', file=sys.stderr)
        return EXIT_DOMAIN_BUSY
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if progress:
            progress.close()
    if interrupted and bag_path is not None and not bag_path.exists():
        BagWriter(bag_path, args.storage, epoch_ns=setup.epoch_ros_ns).close()    # interrupted before the recorder opened it
    summary = run_summary(setup, stats, completed, interrupted, scenario, bag_path, end_reason)
    write_summary(out / 'summary.json', summary)
    if interrupted:
        print(f"\ninterrupted: nodes stopped, bag closed ({summary['end_reason']})", file=sys.stderr)
    elif not completed:
        print(f"\nerror: run not completed: {summary['end_reason']}", file=sys.stderr)
    _print_summary(summary, out)
    if completed:
        return EXIT_OK
    return EXIT_INTERRUPTED if interrupted else EXIT_FAILED


def run_summary(setup: RunSetup, stats: dict[str, Any], completed: bool, interrupted: bool, scenario: Scenario,
                bag_path: Path | None, end_reason: str | None = None) -> dict[str, Any]:
    """What summary.json holds: the run's set-up, its statistics and how it ended.

    Parameters
    ----------
    setup, stats, scenario, bag_path
        The run's set-up, the statistics of the ticks that ran, its scenario and bag.
    completed, interrupted
        How the run ended; a run counts as completed only if every tick of it ran.
    end_reason
        One line saying why a run did not complete (None for a completed run).

    Returns
    -------
    dict
        The summary. A run that did not complete has `completed: false` and
        `requirement_met: false`, and its statistics, kept, are labelled `partial: true` with the
        ticks they cover and the verdict of those ticks alone in `requirement_met_in_ticks_run`.
        A run whose recorder was restarted lists the ticks no bag file holds in
        `recording_gaps` (`from_s`, `to_s`, `ticks`); if there are any, `requirement_met` is
        false and the verdict of the recorded ticks is `requirement_met_in_ticks_recorded`.
    """
    completed = completed and recorded_or_listed(stats) == setup.ticks
    out = {**setup.run_info(), **stats, 'completed': completed, 'interrupted': interrupted,
           'scenario': scenario.source, 'bag': str(bag_path) if bag_path is not None else None}
    unrecorded = unrecorded_ticks(stats)
    if unrecorded:
        # Statistics of the recorded ticks only: nothing vouches for the others.
        out.update(unrecorded_ticks=unrecorded, requirement_met=False, lateral_requirement_met=False,
                   longitudinal_requirement_met=False, requirement_met_in_ticks_recorded=stats.get('requirement_met'))
    if not completed:
        out.update(partial=True, end_reason=end_reason or f'{stats.get("ticks", 0)} of {setup.ticks} ticks ran',
                   requirement_met=False, lateral_requirement_met=False, longitudinal_requirement_met=False,
                   requirement_met_in_ticks_run=stats.get('requirement_met'),
                   ticks_planned=setup.ticks)
    return out


def _print_summary(s: dict[str, Any], out: Path) -> None:
    if 'max_lateral_m' not in s:
        print(f'run did not produce statistics; see {out}')
        return
    verdict = 'MET' if s['requirement_met'] else 'NOT MET'
    if s.get('partial'):
        verdict = f"NOT MET (run incomplete: statistics of {s['ticks']} of {s['ticks_planned']} ticks)"
    startup = f" + {s['startup_s']:.1f} s start-up" if 'startup_s' in s else ''
    print(f"\n{s.get('mode', '?')} run, {s['ticks']:.0f} s sim in {s['wall_s']:.1f} s wall{startup} "
          f"({s['realtime_factor']:.0f}x real time)")
    print(f"  max lateral {s['max_lateral_m']:.3f} m, max |z-d| {s['max_abs_longitudinal_m'] / 1e3:.1f} km "
          f"-> requirement {verdict}")
    print(f"  burns {s['burns']} ({s['correction_burns']} correction), mean drift {_seconds(s['mean_drift_s'])} "
          f"(ideal 4*sqrt(R/a) = {_seconds(s['ideal_drift_s'])}), dv {s['delta_v_total_mps'] * 1e3:.1f} mm/s, "
          f"propellant {s['propellant_used_kg'] * 1e3:.1f} g")
    for gap in s.get('recording_gaps', ()):
        print(f"  NOT RECORDED: ticks {gap['from_s']:.0f}..{gap['to_s']:.0f} s ({gap['ticks']} ticks; "
              f"the recorder was restarted)")
    print(f'  output: {out}/summary.json' + (f', {out}/bag' if s.get('bag') else ''))


def _port_taken(port: int) -> bool:
    """Whether another program listens on `port` of localhost already (0: any free port, never)."""
    if port == 0:
        return False
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        return probe.connect_ex(('127.0.0.1', port)) == 0


def _seconds(value: float | None) -> str:
    return 'n/a' if value is None else f'{value:.0f} s'


class _Progress:
    def __init__(self, duration_s: float):
        self.bar = tqdm(total=int(round(duration_s)), unit='s', desc='sim time', dynamic_ncols=True,
                        file=sys.stderr, mininterval=0.5)

    def update(self, t_s: float, lateral_m: float) -> None:
        self.bar.set_postfix_str(f'r={lateral_m:.3f} m', refresh=False)
        self.bar.update(int(t_s) - self.bar.n)   # tqdm itself limits redraws to mininterval

    def close(self) -> None:
        self.bar.close()
