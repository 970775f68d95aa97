#!/usr/bin/env python3
"""Monte Carlo campaign: N runs of a scenario with per-run dispersions on Dask, then the campaign
report (DIR/campaign.json, DIR/campaign.md, DIR/plots/). Re-running the same command resumes.

With `--compare A.yaml B.yaml`: a paired trade study, both scenarios on the same run seeds (common
random numbers), each side a campaign in DIR/a and DIR/b, then DIR/comparison.json,
DIR/comparison.md and DIR/plots/paired_*.png (paired-t statistics of B − A).

Exit codes: 0 every run completed, 1 some runs failed (they are recorded and the report covers the
rest), 2 bad flags or scenario, or DIR holds a different campaign.
"""
import sys

import _bootstrap

_bootstrap.ensure_venv()

import argparse
import shlex
import time
from pathlib import Path

from dask.utils import parse_bytes

from starshade_msgs_py.params import ParameterError
from starshade_sim.mc.campaign import (
    MODES,
    CampaignConfig,
    CampaignError,
    collect,
    dask_client,
    load_config,
    parse_override,
    run_campaign,
    run_seed,
    scenario_with,
)
from starshade_sim.mc.comparison import ComparisonError, run_comparison, table, write_comparison
from starshade_sim.mc.report import results_table, write_report
from starshade_sim.run.orchestrator import MAX_SEED
from starshade_sim.run.scenario import ScenarioError
from starshade_sim.run.setup import prepare_run


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='monte_carlo.py', description=__doc__.split('\n\n')[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument('--runs', type=int, default=60, help='number of runs')
    p.add_argument('--duration', type=float, default=21600.0, help='sim time per run (s)')
    p.add_argument('--seed', type=int, default=1, help='campaign seed; run i uses a seed derived from (seed, i)')
    p.add_argument('--scenario', type=Path, default=None, help='scenario file (default: packaged worst case)')
    p.add_argument('--set', action='append', default=[], metavar='NODE.KEY=VALUE',
                   help='override a scenario parameter in every run (as run_formation.py --set); repeatable')
    p.add_argument('--compare', nargs=2, type=Path, default=None, metavar=('A.yaml', 'B.yaml'),
                   help='paired comparison of two scenarios on the same run seeds (instead of --scenario)')
    p.add_argument('--set-a', action='append', default=[], metavar='NODE.KEY=VALUE',
                   help='with --compare: override a parameter on side A only (after --set); repeatable')
    p.add_argument('--set-b', action='append', default=[], metavar='NODE.KEY=VALUE',
                   help='with --compare: override a parameter on side B only (after --set); repeatable')
    p.add_argument('--out', type=Path, default=None,
                   help='campaign directory (default runs/mc-<time>, with --compare runs/cmp-<time>)')
    p.add_argument('--workers', type=int, default=2, help='local cluster worker processes')
    p.add_argument('--memory-limit', default='1GB', help='per-worker memory limit of the local cluster')
    p.add_argument('--mode', choices=MODES, default='inprocess',
                   help='inprocess: the cores without DDS (throughput); dds: the node graph per run')
    p.add_argument('--composed', action='store_true',
                   help='DDS mode: every node of a run in the worker process on one executor (faster; '
                        'no crash restart) instead of a process per node')
    p.add_argument('--domain-base', type=int, default=40,
                   help='DDS mode: worker k uses ROS_DOMAIN_ID base + k')
    p.add_argument('--scheduler', default=None, metavar='ADDRESS',
                   help='existing dask.distributed scheduler (e.g. tcp://host:8786) instead of a local cluster')
    p.add_argument('--sensitivity', action='store_true',
                   help='also rerun the first --sensitivity-runs seeds with each dispersion factor zeroed')
    p.add_argument('--sensitivity-runs', type=int, default=10, help='runs per one-factor-at-a-time variant')
    p.add_argument('--report-only', action='store_true',
                   help='rewrite the report of --out from its runs and saved config, without running')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    if args.runs < 1 or args.workers < 1 or args.sensitivity_runs < 1:
        print('error: --runs, --workers and --sensitivity-runs must be at least 1', file=sys.stderr)
        return 2
    if not 0 <= args.seed <= MAX_SEED:
        print(f'error: --seed {args.seed}: must be 0..{MAX_SEED}', file=sys.stderr)
        return 2
    if args.mode == 'dds' and not (args.domain_base >= 0 and args.domain_base + args.workers - 1 <= 232):
        print(f'error: --domain-base {args.domain_base}: domains base..base+workers-1 must lie in 0..232',
              file=sys.stderr)
        return 2
    if args.composed and args.mode != 'dds':
        print('error: --composed needs --mode dds', file=sys.stderr)
        return 2
    if not 1 <= args.duration <= 30 * 86400:
        print(f'error: --duration {args.duration}: must be between 1 s and 30 days', file=sys.stderr)
        return 2
    try:
        parse_bytes(args.memory_limit)
    except ValueError:
        print(f'error: --memory-limit {args.memory_limit}: not a size (e.g. 1GB, 800MiB)', file=sys.stderr)
        return 2
    if args.compare is not None:
        return compare(args, argv)
    if args.set_a or args.set_b:
        print('error: --set-a and --set-b need --compare', file=sys.stderr)
        return 2
    out = args.out or Path('runs') / f'mc-{time.strftime("%Y%m%d-%H%M%S")}'
    try:
        overrides = [parse_override(s) for s in args.set]
        scenario = str(args.scenario.resolve()) if args.scenario else None
        # Fail here, not in every run: the scenario, and every value of a run (its first seed's
        # dispersions drawn and checked as run_formation.py checks them).
        prepare_run(scenario_with(scenario, tuple(overrides)), run_seed(args.seed, 0), args.duration)
        config = CampaignConfig(runs=args.runs, duration_s=args.duration, seed=args.seed, scenario=scenario,
                                mode=args.mode, overrides=overrides, sensitivity=args.sensitivity,
                                sensitivity_runs=args.sensitivity_runs, domain_base=args.domain_base,
                                composed=args.composed)
        timing = None
        if args.report_only:
            config = load_config(out)
        else:
            with dask_client(args.workers, args.scheduler, args.memory_limit) as client:
                timing = run_campaign(config, out, client, progress=not args.no_progress,
                                      command='python scripts/monte_carlo.py ' + shlex.join(argv))
    except (CampaignError, ScenarioError, ParameterError) as e:
        print(f'error: {e}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'\ninterrupted: finished runs are in {out}/runs; re-run the same command to resume',
              file=sys.stderr)
        return 1
    report = write_report(out, config, collect(config, out))
    print(results_table(report))
    if timing:
        print(f"{timing['runs_executed']} runs executed ({timing['runs_skipped']} already done) in "
              f"{timing['wall_s']:.0f} s" + (f" = {timing['runs_per_min']:.1f} runs/min" if timing['runs_per_min'] else ''))
    print(f'report: {out}/campaign.md, {out}/campaign.json, {out}/plots/')
    return 0 if report['runs']['completed'] == report['runs']['planned'] else 1


def compare(args: argparse.Namespace, argv: list[str]) -> int:
    """--compare A B: run (or resume) both sides, then write the paired comparison."""
    if args.scenario is not None or args.sensitivity:
        print('error: --compare takes its two scenarios itself; --scenario and --sensitivity do not apply',
              file=sys.stderr)
        return 2
    out = args.out or Path('runs') / f'cmp-{time.strftime("%Y%m%d-%H%M%S")}'
    try:
        common = [parse_override(s) for s in args.set]
        configs = {}
        for side, path, extra in (('a', args.compare[0], args.set_a), ('b', args.compare[1], args.set_b)):
            overrides = common + [parse_override(s) for s in extra]
            scenario = str(path.resolve())
            scenario_with(scenario, tuple(overrides))     # fail here, not in every run
            configs[side] = CampaignConfig(runs=args.runs, duration_s=args.duration, seed=args.seed,
                                           scenario=scenario, mode=args.mode, overrides=overrides,
                                           domain_base=args.domain_base, composed=args.composed)
        timings = None
        if args.report_only:
            configs = {side: load_config(out / side) for side in configs}
        else:
            with dask_client(args.workers, args.scheduler, args.memory_limit) as client:
                timings = run_comparison(configs['a'], configs['b'], out, client, progress=not args.no_progress,
                                         command='python scripts/monte_carlo.py ' + shlex.join(argv))
    except (CampaignError, ComparisonError, ScenarioError) as e:
        print(f'error: {e}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'\ninterrupted: finished runs are in {out}/a/runs and {out}/b/runs; re-run the same command '
              'to resume', file=sys.stderr)
        return 1
    report = write_comparison(out, configs)
    print(table(report))
    for side, timing in (timings or {}).items():
        print(f"side {side}: {timing['runs_executed']} runs executed ({timing['runs_skipped']} already done) in "
              f"{timing['wall_s']:.0f} s")
    print(f'report: {out}/comparison.md, {out}/comparison.json, {out}/plots/')
    complete = all(report[side]['completed'] == report['runs'] for side in ('a', 'b'))
    return 0 if complete else 1


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
