#!/usr/bin/env python3
"""Benchmark of every way to run the default scenario (6 h of sim time, seed 1, by default):
in-process without and with a bag, composed (every node in one process over DDS) with a bag,
process-per-node over DDS with a bag, and a bare 6-process rclpy ring of as many cycles as the run
has ticks (scripts/bench_ring.py: the in-run floor of a process-per-node graph), measured in the
same sitting. Prints a table to paste into the README (wall, real-time factor, ratio to the ring,
CPU of every process, peak memory, bag size, the per-tick split between the cores and the rest),
then the cores' own timings. Numbers, not assertions: quote them in notes. On a loaded machine
compare ratios to the ring and CPU time, not wall time.

    python scripts/bench.py [--duration 21600] [--modes inprocess,inprocess-bag,composed,dds,ring]
                            [--skip-dds] [--out runs/bench] [--domain-id 42]
    python scripts/bench.py --foxglove-overhead [--duration 1800] [--repeat 2]
                            # the DDS run without --foxglove, and with it: no client, the layout's
                            # topics watched, every topic watched (scripts/bench_foxglove.py)
    python scripts/bench.py --campaign [RUNS]      # only a RUNS (60) x --duration campaign, 2 workers
"""
import argparse
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import _bootstrap

_bootstrap.ensure_venv()

from bench_foxglove import foxglove_overhead
from bench_ring import run_ring
from starshade_msgs_py import jsonio

# label, run_formation.py flags; the ring is its own row
MODES = {
    'inprocess': ('in-process, no bag', ['--in-process', '--no-bag']),
    'inprocess-bag': ('in-process + bag', ['--in-process']),
    'composed': ('composed DDS + bag', ['--composed']),
    'dds': ('process-per-node DDS + bag', []),
}
RING = 'ring'
DDS_MODES = ('composed', 'dds')


def _dir_mb(path: Path) -> float:
    return sum(f.stat().st_size for f in path.rglob('*') if f.is_file()) / 1e6 if path.exists() else 0.0


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _run_formation(args: list[str]) -> tuple[dict, float, float, float]:
    """Run the orchestrator as a child; return its summary, its wall time, the CPU time of it
    and every process it started (start-up included), and the largest peak RSS (MB) of any
    process waited for so far."""
    t0, cpu0 = time.perf_counter(), _children_cpu_s()
    subprocess.run([sys.executable, str(_bootstrap.ROOT / 'scripts' / 'run_formation.py'), '--no-progress', *args],
                   check=True, stdout=subprocess.DEVNULL)
    wall, cpu = time.perf_counter() - t0, _children_cpu_s() - cpu0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    out = Path(args[args.index('--out') + 1])
    return jsonio.loads((out / 'summary.json').read_text()), wall, cpu, peak / 1024.0


def _core_timings(n: int) -> dict[str, float]:
    """Every core's step, µs per tick (mean over `n` ticks of the default scenario, open loop, no
    burn): what the in-process loop calls each tick; the rest of its tick is glue. `n` is the
    runs' length: the one-off costs (the first ticks' set-up, the ephemeris and orbit chunks the
    environment builds as it goes) then weigh per tick as they do in the runs."""
    import numpy as np

    from starshade_gnc.allocator import ThrustAllocator
    from starshade_gnc.config import AllocatorConfig, ControllerConfig, EstimatorConfig
    from starshade_gnc.deadband import DeadbandController
    from starshade_gnc.estimator import Estimator
    from starshade_msgs_py.params import component_rng
    from starshade_msgs_py.topics import (
        NODE_ALLOCATOR,
        NODE_ATTITUDE,
        NODE_CONTROLLER,
        NODE_ESTIMATOR,
        NODE_RANGE,
        NODE_SHEAR,
    )
    from starshade_msgs_py.types import DeltaVCommand
    from starshade_sensing.attitude import AttitudeSensor
    from starshade_sensing.config import AttitudeSensorConfig, RangeConfig, ShearConfig
    from starshade_sensing.range import RangeSensor
    from starshade_sensing.shear import ShearSensor
    from starshade_sim.run.scenario import load_scenario
    from starshade_sim.run.setup import prepare_run

    setup = prepare_run(load_scenario(), 1, n)
    p = setup.node_params
    env = setup.environment
    shear = ShearSensor(ShearConfig.from_params(p[NODE_SHEAR]), component_rng(1, NODE_SHEAR))
    rng_s = RangeSensor(RangeConfig.from_params(p[NODE_RANGE]), component_rng(1, NODE_RANGE))
    att = AttitudeSensor(AttitudeSensorConfig.from_params(p[NODE_ATTITUDE]), component_rng(1, NODE_ATTITUDE))
    est = Estimator(EstimatorConfig.from_params(p[NODE_ESTIMATOR]))
    ctl = DeadbandController(ControllerConfig.from_params(p[NODE_CONTROLLER]))
    alloc = ThrustAllocator(AllocatorConfig.from_params(p[NODE_ALLOCATOR]))
    t = {'environment_truth_and_step': 0.0, 'shear_and_range_observe': 0.0, 'attitude_observe': 0.0,
         'estimator_step': 0.0, 'controller_step': 0.0, 'allocator_step (no burn)': 0.0}
    for _ in range(n):
        a = time.perf_counter()
        truth = env.truth()
        b = time.perf_counter()
        s, r = shear.observe(truth.relative, truth.relative_accel), rng_s.observe(truth.relative, truth.relative_accel)
        c = time.perf_counter()
        measured = att.observe(truth.attitude)
        d = time.perf_counter()
        e, _ = est.step(truth.stamp_ns, s, r, None)
        f = time.perf_counter()
        ctl.step(e)
        g = time.perf_counter()
        # open loop, as every tick without a burn: the zero command, the allocator's and the
        # environment's path of nearly every tick (a burn's allocation is timed below)
        thrusters, _ = alloc.step(DeltaVCommand(truth.stamp_ns, np.zeros(3)), measured)
        h = time.perf_counter()
        env.step(thrusters)
        i = time.perf_counter()
        t['environment_truth_and_step'] += (b - a) + (i - h)
        t['shear_and_range_observe'] += c - b
        t['attitude_observe'] += d - c
        t['estimator_step'] += f - d
        t['controller_step'] += g - f
        t['allocator_step (no burn)'] += h - g
    return {k: v / n * 1e6 for k, v in t.items()}


def _allocation_timing(n: int = 60) -> dict[str, float]:
    """Allocator: mean and worst time per burn over lateral/mixed Δv at many spin phases."""
    import math

    import numpy as np
    from scipy.spatial.transform import Rotation

    from starshade_gnc.allocator import ThrustAllocator
    from starshade_gnc.config import ALLOCATOR_PARAMS, AllocatorConfig
    from starshade_msgs_py.params import validate
    from starshade_msgs_py.types import NS_PER_S, Attitude, DeltaVCommand

    alloc = ThrustAllocator(AllocatorConfig.from_params(validate(ALLOCATOR_PARAMS, {})))
    times = []
    for k in range(n):
        ph = 0.37 * k
        dv = 9e-3 * np.array([math.cos(ph), math.sin(ph), 0.3 * math.sin(3 * ph)])
        att = Attitude(k * NS_PER_S, Rotation.from_euler('zx', [ph, 0.017]).as_quat(),
                       np.array([0.0, 0.0, math.radians(2.0)]))
        t0 = time.perf_counter()
        alloc.step(DeltaVCommand(k * NS_PER_S, dv), att)
        times.append(time.perf_counter() - t0)
    return {'allocation per burn, mean (ms)': 1e3 * sum(times) / n, 'allocation per burn, worst (ms)': 1e3 * max(times)}


def _lowfs_timings(n: int = 200) -> dict[str, float]:
    """Image sensor: library build (±1.5 m at 2 cm, empty cache), its memory, one match."""
    import tempfile

    import numpy as np

    from starshade_sensing.lowfs.matcher import match
    from starshade_sensing.lowfs.sensor import LowfsCamera
    with tempfile.TemporaryDirectory() as cache:
        t0 = time.perf_counter()
        cam = LowfsCamera.create('blue', 1.5, 0.02, Path(cache), 1.0, 8.0, 0.0)
        build = time.perf_counter() - t0
        rng = np.random.default_rng(0)
        frames = [cam.expected_image_e(rng.uniform(-1, 1, 2)) + rng.normal(0, 2, cam.library.images.shape[1])
                  for _ in range(n)]
        t0 = time.perf_counter()
        for f in frames:
            match(cam.library, f, 0.0, 4.0)
        per_match = (time.perf_counter() - t0) / n
    return {'library build (s)': build, 'library memory (MB)': cam.library.nbytes / 1e6,
            'one match (ms)': per_match * 1e3}


def campaign_benchmark(runs: int = 60, duration_s: float = 21600.0, workers: int = 2) -> dict[str, float]:
    """A Monte Carlo campaign (in-process runs of the default scenario, campaign seed 1) on a
    fresh local cluster: wall time from starting the cluster to the last record written, the
    campaign session's own wall time, and the CPU of the runs (the sum of the records' `cpu_s`:
    unlike wall time it does not grow with other jobs on the machine)."""
    import tempfile

    from starshade_sim.mc.campaign import CampaignConfig, collect, dask_client, run_campaign

    config = CampaignConfig(runs=runs, duration_s=duration_s, seed=1)
    with tempfile.TemporaryDirectory() as folder:
        t0 = time.perf_counter()
        with dask_client(workers) as client:
            started = time.perf_counter()
            timing = run_campaign(config, Path(folder), client, progress=False)
        total = time.perf_counter() - t0
        records = collect(config, Path(folder))['baseline']
    return {'campaign wall, cluster start to end (s)': total, 'cluster start (s)': started - t0,
            'runs wall (s)': timing['wall_s'], 'runs failed': float(timing['runs_failed']),
            'CPU of the runs, sum (s)': sum(r['cpu_s'] for r in records),
            'CPU per run, mean (s)': sum(r['cpu_s'] for r in records) / len(records)}


def _table(rows: list[dict], ticks: int, cores_us: float, ring: dict | None) -> list[str]:
    """The benchmark as Markdown table lines (README-ready)."""
    lines = ['| run | loop wall (s) | start-up (s) | real-time factor | × ring (wall) | CPU, all processes (s) '
             '| × ring (CPU) | µs per tick: all / cores / rest | peak RSS (MB) | bag (MB) |',
             '|---|---|---|---|---|---|---|---|---|---|']
    for r in rows:
        per_tick = r['loop_s'] / ticks * 1e6
        wall_x = f"{r['loop_s'] / ring['wall_s']:.2f}" if ring else '–'
        cpu_x = f"{r['cpu_s'] / ring['cpu_total_s']:.2f}" if ring else '–'
        split = f'{per_tick:,.0f} / {cores_us:.0f} / {per_tick - cores_us:,.0f}' if r['cores'] else f'{per_tick:,.0f}'
        bag = f"{r['bag_mb']:.1f}" if r['bag_mb'] else '–'
        lines.append(f"| {r['label']} | {r['loop_s']:.1f} | {r['startup_s']:.1f} | {ticks / r['loop_s']:,.0f}× "
                     f"| {wall_x} | {r['cpu_s']:.1f} | {cpu_x} | {split} | {r['peak_mb']:.0f} | {bag} |")
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--duration', type=float, default=21600.0, help='sim time per run (s)')
    ap.add_argument('--out', type=Path, default=Path('runs/bench'))
    ap.add_argument('--modes', default=','.join([*MODES, RING]),
                    help=f'comma-separated, in the order to run: {", ".join([*MODES, RING])}')
    ap.add_argument('--skip-dds', action='store_true', help='leave out the DDS modes and the ring')
    ap.add_argument('--foxglove-overhead', action='store_true',
                    help='only the DDS run without --foxglove and with it (no client, a client on the '
                         'layout topics, on all topics), --repeat times each, and what it costs')
    ap.add_argument('--repeat', type=int, default=2, help='--foxglove-overhead: runs of each variant')
    ap.add_argument('--domain-id', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', '42')),
                    help='ROS domain of the DDS runs (the ring uses the next one)')
    ap.add_argument('--campaign', type=int, nargs='?', const=60, default=None, metavar='RUNS',
                    help='only a Monte Carlo campaign: RUNS (60) runs of --duration on 2 workers')
    args = ap.parse_args()
    if args.campaign is not None:
        print(f'\ncampaign: {args.campaign} x {args.duration:.0f} s in-process runs, 2 workers')
        for k, v in campaign_benchmark(args.campaign, args.duration).items():
            print(f'  {k:<42}{v:9.1f}')
        return 0
    if args.foxglove_overhead:
        print('\n'.join(foxglove_overhead(_run_formation, args.out, args.duration, args.domain_id, args.repeat)))
        return 0
    stamp = time.strftime('%H%M%S')
    rows = []
    d = str(int(args.duration))
    ticks = int(args.duration)
    modes = [m.strip() for m in args.modes.split(',') if m.strip()]
    unknown = sorted(set(modes) - {*MODES, RING})
    if unknown:
        ap.error(f'--modes: unknown {", ".join(unknown)}')
    if args.skip_dds:
        modes = [m for m in modes if m not in (*DDS_MODES, RING)]
    runs = [(m, *MODES[m]) for m in modes if m != RING]
    cores = _core_timings(ticks)
    cores_us = sum(cores.values())
    ring = None
    for mode in modes:
        if mode == RING:
            cpu0 = _children_cpu_s()
            t0 = time.perf_counter()
            ring = run_ring(ticks, domain=args.domain_id + 1)
            rows.append({'label': 'bare 6-process rclpy ring', 'loop_s': ring['wall_s'],
                         'startup_s': time.perf_counter() - t0 - ring['wall_s'], 'cpu_s': _children_cpu_s() - cpu0,
                         'peak_mb': ring['peak_rss_mb'], 'bag_mb': 0.0, 'cores': False})
            continue
        _, label, extra = next(r for r in runs if r[0] == mode and not any(x['label'] == r[1] for x in rows))
        if mode in DDS_MODES:
            extra = ['--domain-id', str(args.domain_id), *extra]
        out = args.out / f'{stamp}-{mode}-{len(rows)}'
        summary, wall, cpu, peak = _run_formation(['--duration', d, '--seed', '1', '--out', str(out), *extra])
        rows.append({'label': label, 'loop_s': summary['wall_s'], 'startup_s': wall - summary['wall_s'], 'cpu_s': cpu,
                     'peak_mb': summary.get('peak_rss_total_mb', summary.get('peak_rss_mb', peak)),
                     'bag_mb': _dir_mb(out / 'bag'), 'cores': True})
    if ring is not None:     # the ring's CPU as the table compares it: start-up included, as the runs'
        ring = {**ring, 'cpu_total_s': next(r['cpu_s'] for r in rows if r['label'].startswith('bare'))}
    print(f'\nscenario: default worst case, {args.duration:.0f} s of sim time ({ticks} ticks), seed 1; '
          f'{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the end')
    print('\n'.join(_table(rows, ticks, cores_us, ring)))
    print('(loop wall: tick 0 to the last tick; start-up: the rest of the command. CPU: user + system of every '
          'process of the run, start-up included. peak RSS: in-process and composed = the one process; '
          'process-per-node = all node processes together, sampled each 0.5 s; the ring: its members together. '
          'cores: the cores\' own work per tick, below; rest = everything else: messages, executors, glue)')
    print(f'\ncore step timings (µs per 1 s tick, mean over {ticks} ticks, as the runs):')
    for k, v in cores.items():
        print(f'  {k:<28}{v:8.1f}')
    print(f'  {"sum (the cores per tick)":<28}{cores_us:8.1f}')
    for k, v in _allocation_timing().items():
        print(f'  {k:<34}{v:8.2f}')
    print('\nLOWFS image sensor (blue band, ±1.5 m at 2 cm):')
    for k, v in _lowfs_timings().items():
        print(f'  {k:<26}{v:8.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
