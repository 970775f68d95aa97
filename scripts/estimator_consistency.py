#!/usr/bin/env python3
"""Estimator consistency in closed-loop in-process runs: NEES of the published estimate against the
truth at fixed checkpoints (mean over runs) and NIS of every used sample, with χ² / binomial bounds
at a family-wise level (starshade_sim.mc.consistency). Prints markdown tables; --json writes all.

Exit codes: 0 every statistic inside its bounds, 1 some outside, 2 bad flags or scenario.
"""
import sys

import _bootstrap

_bootstrap.ensure_venv()

import argparse
import json
from pathlib import Path

from starshade_sim.mc.campaign import CampaignError, parse_override, run_seed, scenario_with
from starshade_sim.mc.consistency import closed_loop, markdown
from starshade_sim.run.scenario import ScenarioError


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog='estimator_consistency.py', description=__doc__.split('\n\n')[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument('--runs', type=int, default=20, help='independent runs')
    p.add_argument('--duration', type=float, default=3601.0, help='sim time per run (s)')
    p.add_argument('--every', type=float, default=600.0, help='NEES checkpoint spacing (s)')
    p.add_argument('--seed', type=int, default=1, help='campaign seed; run i uses the campaign run seed (seed, i)')
    p.add_argument('--scenario', type=Path, default=None, help='scenario file (default: packaged worst case)')
    p.add_argument('--set', action='append', default=[], metavar='NODE.KEY=VALUE',
                   help='override a scenario parameter (as run_formation.py --set); repeatable')
    p.add_argument('--alpha', type=float, default=0.01, help='family-wise level of the bounds')
    p.add_argument('--json', type=Path, default=None, help='write the full result here')
    args = p.parse_args(argv)
    if args.runs < 2 or not 0 < args.every < args.duration or not 0 < args.alpha < 1:
        print('error: need --runs ≥ 2, 0 < --every < --duration and 0 < --alpha < 1', file=sys.stderr)
        return 2
    try:
        scenario = scenario_with(str(args.scenario) if args.scenario else None,
                                 tuple(parse_override(s) for s in args.set))
    except (CampaignError, ScenarioError) as e:
        print(f'error: {e}', file=sys.stderr)
        return 2
    checkpoints = [args.every * k for k in range(1, int((args.duration - 1) // args.every) + 1)]
    seeds = [run_seed(args.seed, i) for i in range(args.runs)]
    result = closed_loop(scenario, seeds, args.duration, checkpoints, alpha=args.alpha)
    print(markdown(result))
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=1, allow_nan=False) + '\n')
    return 0 if result['inside'] else 1


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
