#!/usr/bin/env python3
"""Benchmark of the environment core: construction, 1 s coasting steps (including the hourly
table builds, amortised), truth() per tick, and one burn step; prints the lateral relative
acceleration of the worst-case and nominal-L2 scenarios. Numbers, not assertions.

    python scripts/bench_env.py [--steps 21600]
"""
import argparse
import time

import _bootstrap

_bootstrap.ensure_venv()

import numpy as np

from starshade_env.config import default_config
from starshade_env.environment import Environment
from starshade_msgs_py.types import ThrusterCommand


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--steps', type=int, default=21600, help='1 s steps to time (default 6 h)')
    steps = ap.parse_args().steps

    t0 = time.perf_counter()
    env = Environment(default_config(), np.random.default_rng(0))
    env.truth()
    print(f'construction + first hour of tables: {time.perf_counter() - t0:.3f} s')
    a = env.truth().relative_accel.acceleration
    print(f'worst case: lateral {np.hypot(a[0], a[1]) * 1e6:.3f} µm/s², longitudinal {a[2] * 1e6:.3f} µm/s², '
          f'LOS azimuth {np.degrees(env.los_azimuth_rad):.3f}°')
    nominal = Environment(default_config(**{'orbit.ax_m': 0.0, 'orbit.az_m': 0.0}), np.random.default_rng(0))
    a = nominal.truth().relative_accel.acceleration
    print(f'nominal L2: lateral {np.hypot(a[0], a[1]) * 1e6:.3f} µm/s²')

    blocks = []
    t0 = time.perf_counter()
    for _ in range(steps // 600):
        tb = time.perf_counter()
        for _ in range(600):
            env.step(None)
        blocks.append((time.perf_counter() - tb) / 600)
    dt = time.perf_counter() - t0
    # the best 10-minute block shows the cost without other processes competing for the CPU
    print(f'step(None): {dt / len(blocks) / 600 * 1e6:.1f} µs per 1 s step over {len(blocks) * 600} steps '
          f'({dt:.2f} s total, hourly table builds included); best 600-step block {min(blocks) * 1e6:.1f} µs')

    env = Environment(default_config(), np.random.default_rng(0))
    t0 = time.perf_counter()
    for _ in range(steps):
        env.truth()
        env.step(None)
    dt = time.perf_counter() - t0
    print(f'truth() + step(None): {dt / steps * 1e6:.1f} µs per tick')

    on = np.zeros(16)
    on[0] = on[1] = 0.5
    t0 = time.perf_counter()
    n = 200
    for _ in range(n):
        env.step(ThrusterCommand(env.t_ns, on))
    print(f'step with a burn every tick: {(time.perf_counter() - t0) / n * 1e6:.1f} µs per step')


if __name__ == '__main__':
    main()
