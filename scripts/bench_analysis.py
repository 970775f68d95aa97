#!/usr/bin/env python3
"""Benchmark of the bag analysis (target: a 6 h bag in ≤ 10 s including plots). Numbers, not
assertions: wall and CPU time of load / metrics / plots, and of the whole analyze_bag command.

    python scripts/bench_analysis.py [BAG]      (default: makes a 6 h in-process run in runs/bench-analysis)

CPU time is quoted next to wall time because other jobs on these 2-core machines stretch the
wall time without changing the work done.
"""
import subprocess
import sys
import time
from pathlib import Path

import _bootstrap

_bootstrap.ensure_venv()

from starshade_sim.bag import analysis
from starshade_sim.bag.plots import make_plots


def _timed(fn, *args, **kw):
    w, c = time.perf_counter(), time.process_time()
    out = fn(*args, **kw)
    return out, time.perf_counter() - w, time.process_time() - c


def main() -> int:
    if len(sys.argv) > 1:
        bag = Path(sys.argv[1])
    else:
        run = _bootstrap.ROOT / 'runs' / 'bench-analysis'
        bag = run / 'bag'
        if not (bag / 'metadata.yaml').is_file():
            print(f'making a 6 h in-process run in {run} ...', flush=True)
            subprocess.run([sys.executable, str(_bootstrap.ROOT / 'scripts' / 'run_formation.py'), '--in-process',
                            '--duration', '21600', '--out', str(run), '--no-progress'], check=True,
                           stdout=subprocess.DEVNULL)
    out = bag.parent / 'analysis-bench'
    out.mkdir(parents=True, exist_ok=True)
    data, w1, c1 = _timed(analysis.load, bag)
    report, w2, c2 = _timed(analysis.analyze, data, summary=analysis.find_summary(bag))
    _, w3, c3 = _timed(make_plots, data, report, out)
    print(f'bag {bag}: {report["bag"]["ticks"]} ticks, {sum(data.counts.values())} messages')
    for name, w, c in (('load', w1, c1), ('metrics', w2, c2), ('plots', w3, c3), ('total', w1 + w2 + w3, c1 + c2 + c3)):
        print(f'  {name:8s} wall {w:6.2f} s   cpu {c:6.2f} s')
    t0 = time.perf_counter()
    subprocess.run([sys.executable, str(_bootstrap.ROOT / 'scripts' / 'analyze_bag.py'), str(bag), '--out', str(out)],
                   check=True, stdout=subprocess.DEVNULL)
    print(f'  analyze_bag.py command, interpreter start included: wall {time.perf_counter() - t0:.2f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
