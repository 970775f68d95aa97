"""`run_formation.py`: validate the scenario, draw the run's dispersions, then run the graph —
every node as its own process over DDS (default) or the same cores in-process — and write
`DIR/params.yaml`, `DIR/bag/`, `DIR/summary.json`.

Exit codes: 0 run completed, 1 run failed or interrupted, 2 bad scenario or flags,
3 the ROS domain is already in use by another run.
"""
from __future__ import annotations

import argparse
import ctypes
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from starshade_msgs_py.topics import GRAPH_NODES, NODE_CONTROLLER, NODE_ENV, NODE_ESTIMATOR, NODE_RECORDER

from .run import RunSetup, prepare_run, run_inprocess, write_summary
from .scenario import ScenarioError, load_scenario, write_params_file

# Same entry points as the console scripts in pyproject.toml, started with this interpreter.
ENTRY_POINTS = {
    NODE_ENV: ('starshade_env.node', 'main'),
    'shear_sensor': ('starshade_sensing.nodes', 'shear_main'),
    'range_sensor': ('starshade_sensing.nodes', 'range_main'),
    'attitude_sensor': ('starshade_sensing.nodes', 'attitude_main'),
    'estimator': ('starshade_gnc.nodes', 'estimator_main'),
    NODE_CONTROLLER: ('starshade_gnc.nodes', 'controller_main'),
    'thrust_allocator': ('starshade_gnc.nodes', 'allocator_main'),
    NODE_RECORDER: ('starshade_sim.recorder', 'main'),
}
EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_DOMAIN_BUSY = 0, 1, 2, 3
MAX_RESTARTS = 3        # per node and run


class Interrupted(Exception):
    pass


def build_parser() -> argparse.ArgumentParser:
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
    p.add_argument('--no-bag', action='store_true', help='do not write a bag')
    p.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap', help='bag storage')
    p.add_argument('--set', action='append', default=[], metavar='NODE.KEY=VALUE',
                   help='override one scenario parameter (VALUE parsed as YAML), e.g. '
                        'deadband_controller.enabled=false; repeatable')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    return p


def _apply_sets(scenario, sets: list[str]):
    for item in sets:
        key, sep, value = item.partition('=')
        node, dot, name = key.partition('.')
        if not sep or not dot or not name:
            raise ScenarioError(f'--set {item}: expected NODE.KEY=VALUE')
        scenario = scenario.with_params(node, **{name: yaml.safe_load(value)})
    return scenario


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.duration < 1 or args.duration > 30 * 86400:
        print(f'error: --duration {args.duration}: must be between 1 s and 30 days', file=sys.stderr)
        return EXIT_USAGE
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        print(f'error: --domain-id {args.domain_id}: must be 0..232', file=sys.stderr)
        return EXIT_USAGE
    try:
        scenario = _apply_sets(load_scenario(args.scenario), args.set)
    except ScenarioError as e:
        print(f'error: {e}', file=sys.stderr)
        return EXIT_USAGE
    out = args.out or Path('runs') / f'{time.strftime("%Y%m%d-%H%M%S")}-seed{args.seed}'
    bag_path = None if args.no_bag else out / 'bag'
    if bag_path is not None and bag_path.exists():
        print(f'error: {bag_path} already exists; choose another --out', file=sys.stderr)
        return EXIT_USAGE
    out.mkdir(parents=True, exist_ok=True)

    setup = prepare_run(scenario, args.seed, args.duration)
    write_params_file(out / 'params.yaml', setup.node_params)
    progress = None if args.no_progress else _Progress(args.duration)
    completed = interrupted = False

    def on_signal(signum, frame):
        raise Interrupted()
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        if args.in_process:
            try:
                stats = run_inprocess(setup, bag_path, args.storage, progress.update if progress else None)
                completed = True
            except Interrupted:     # run_inprocess closed the bag on the way out
                stats, interrupted = {}, True
        else:
            stats, completed, interrupted = run_dds(setup, out, bag_path, args, progress)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if progress:
            progress.close()
    if interrupted:
        print('\ninterrupted: nodes stopped, bag closed', file=sys.stderr)
    summary = {**setup.run_info(), **stats, 'completed': completed, 'interrupted': interrupted,
               'scenario': scenario.source, 'bag': str(bag_path) if bag_path is not None else None}
    write_summary(out / 'summary.json', summary)
    _print_summary(summary, out)
    return EXIT_OK if completed else EXIT_FAILED


def _print_summary(s: dict[str, Any], out: Path) -> None:
    if 'max_lateral_m' not in s:
        print(f'run did not produce statistics; see {out}')
        return
    verdict = 'MET' if s['requirement_met'] else 'NOT MET'
    startup = f" + {s['startup_s']:.1f} s start-up" if 'startup_s' in s else ''
    print(f"\n{s.get('mode', '?')} run, {s['ticks']:.0f} s sim in {s['wall_s']:.1f} s wall{startup} "
          f"({s['realtime_factor']:.0f}x real time)")
    print(f"  max lateral {s['max_lateral_m']:.3f} m, max |z-d| {s['max_abs_longitudinal_m'] / 1e3:.1f} km "
          f"-> requirement {verdict}")
    print(f"  burns {s['burns']} ({s['correction_burns']} correction), mean drift {s['mean_drift_s']:.0f} s "
          f"(ideal 4*sqrt(R/a) = {s['ideal_drift_s']:.0f} s), dv {s['delta_v_total_mps'] * 1e3:.1f} mm/s, "
          f"propellant {s['propellant_used_kg'] * 1e3:.1f} g")
    print(f'  output: {out}/summary.json' + (f', {out}/bag' if s.get('bag') else ''))


class _Progress:
    def __init__(self, duration_s: float):
        from tqdm import tqdm
        self.bar = tqdm(total=int(round(duration_s)), unit='s', desc='sim time', dynamic_ncols=True,
                        file=sys.stderr, mininterval=0.5)

    def update(self, t_s: float, lateral_m: float) -> None:
        self.bar.set_postfix_str(f'r={lateral_m:.3f} m', refresh=False)
        self.bar.update(int(t_s) - self.bar.n)   # tqdm itself limits redraws to mininterval

    def close(self) -> None:
        self.bar.close()


# ----------------------------------------------------------------------------- DDS mode

def _die_with_parent() -> None:
    """Children get SIGTERM (and close cleanly) if the orchestrator itself is killed."""
    try:
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    except OSError:
        pass


def node_command(node: str, params_file: Path) -> list[str]:
    module, func = ENTRY_POINTS[node]
    return [sys.executable, '-c', f'from {module} import {func}; raise SystemExit({func}())',
            '--ros-args', '--params-file', str(params_file)]


def graph_params(setup: RunSetup, bag_path: Path | None, storage: str, stats_path: Path,
                 realtime: bool = False) -> dict[str, dict[str, Any]]:
    """Every node's parameters for a DDS run, the recorder's included."""
    params = {**setup.node_params}
    params[NODE_ENV] = {**params[NODE_ENV], 'realtime': bool(realtime)}
    params[NODE_RECORDER] = {
        'seed': setup.seed, 'use_sim_time': True, 'bag_path': str(bag_path) if bag_path else '',
        'storage': storage, 'stats_path': str(stats_path),
        'formation_distance_m': params[NODE_ENV]['formation.distance_m'],
        'targeting_radius_m': params[NODE_CONTROLLER]['targeting_radius_m'],
    }
    return params


def run_dds(setup: RunSetup, out: Path, bag_path: Path | None, args, progress) -> tuple[dict, bool, bool]:
    """Start every node as a process, follow the run, stop everything. Returns the recorder's
    statistics (also of an interrupted run: the recorder closes its bag and writes them on
    SIGINT), whether the run completed, and whether it was interrupted."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from starshade_msgs_py import ros
    from starshade_msgs_py.rosnode import RELIABLE
    from geometry_msgs.msg import AccelWithCovarianceStamped
    from nav_msgs.msg import Odometry

    domain = args.domain_id if args.domain_id is not None else int(os.environ.get('ROS_DOMAIN_ID', '0'))
    child_env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    stats_path = out / 'recorder_stats.json'
    params = graph_params(setup, bag_path, args.storage, stats_path, realtime=args.realtime)
    params_file = out / 'params.yaml'
    write_params_file(params_file, params)
    logs = out / 'logs'
    logs.mkdir(exist_ok=True)

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    monitor = rclpy.create_node('run_formation_monitor')
    latest = {'t': 0.0, 'r': 0.0, 'first_wall': None}

    def on_truth(msg):
        if latest['first_wall'] is None:
            latest['first_wall'] = time.perf_counter()
        s = ros.relative_from_msg(msg)
        latest['t'], latest['r'] = s.stamp_ns / 1e9, float((s.position[0] ** 2 + s.position[1] ** 2) ** 0.5)
    monitor.create_subscription(Odometry, '/truth/relative', on_truth, RELIABLE)
    latest_estimate = {'odom': None, 'value': None}

    def on_odom(msg):
        latest_estimate['odom'] = msg

    def on_accel(msg):
        odom = latest_estimate['odom']
        if odom is not None and odom.header.stamp == msg.header.stamp:
            latest_estimate['value'] = ros.estimate_from_msgs(odom, msg)
    monitor.create_subscription(Odometry, '/gnc/estimate', on_odom, RELIABLE)
    monitor.create_subscription(AccelWithCovarianceStamped, '/gnc/accel_estimate', on_accel, RELIABLE)
    restarts: dict[str, list[dict]] = {n: [] for n in ENTRY_POINTS}

    procs: dict[str, subprocess.Popen] = {}
    cpu: dict[str, float] = {}
    peak_rss = 0.0
    wall0 = time.perf_counter()
    completed = interrupted = False
    wall = 0.0
    try:
        busy = _our_nodes_in_domain(monitor)
        if busy:
            print(f'error: ROS_DOMAIN_ID {domain} already has nodes of a formation run ({", ".join(busy)}); '
                  f'use another --domain-id', file=sys.stderr)
            raise SystemExit(EXIT_DOMAIN_BUSY)
        def start(node: str, params_path: Path) -> None:
            log = open(logs / f'{node}.log', 'ab')
            procs[node] = subprocess.Popen(node_command(node, params_path), env=child_env, stdout=log,
                                           stderr=subprocess.STDOUT, preexec_fn=_die_with_parent)
        for node in (*GRAPH_NODES, NODE_RECORDER):
            start(node, params_file)
        wall0 = time.perf_counter()
        next_sample = 0.0
        while True:
            rclpy.spin_once(monitor, timeout_sec=0.1)
            if progress:
                progress.update(latest['t'], latest['r'])
            if time.monotonic() >= next_sample:
                next_sample = time.monotonic() + 0.5
                peak_rss = max(peak_rss, sum(_rss_mb(p.pid) for p in procs.values()))
            env_code = procs[NODE_ENV].poll()
            if env_code is not None:
                completed = env_code == 0
                break
            # The recorder ends by itself (code 0) once it has every tick of a finished run.
            dead = [n for n, p in procs.items() if p.poll() is not None
                    and not (n == NODE_RECORDER and p.returncode == 0)]
            fatal = [n for n in dead if n == NODE_RECORDER or len(restarts[n]) >= MAX_RESTARTS]
            if fatal:
                print(f'\nerror: node {fatal[0]} exited with code {procs[fatal[0]].returncode}; '
                      f'see {logs / (fatal[0] + ".log")}', file=sys.stderr)
                break
            for node in dead:
                # A crashed node comes back with its parameters (the estimator also with its last
                # published estimate); the ticks it misses time out in the environment's lockstep.
                restarts[node].append({'sim_time_s': latest['t'], 'exit_code': procs[node].returncode})
                node_params = {node: dict(params[node])}
                if node == NODE_ESTIMATOR and latest_estimate['value'] is not None:
                    node_params[node].update(_restore_params(latest_estimate['value']))
                restart_file = out / f'params.restart-{node}-{len(restarts[node])}.yaml'
                write_params_file(restart_file, node_params)
                print(f'\nwarning: node {node} died (code {procs[node].returncode}) at sim time '
                      f'{latest["t"]:.0f} s; restarting it', file=sys.stderr)
                start(node, restart_file)
        if completed:
            _wait(procs[NODE_RECORDER], 30.0)
    except Interrupted:
        interrupted = True
    finally:
        wall = time.perf_counter() - wall0
        cpu = {n: _cpu_s(p.pid) for n, p in procs.items()}
        _stop_all(procs)
        monitor.destroy_node()
        rclpy.try_shutdown()
    if not completed and procs.get(NODE_ENV) is not None and procs[NODE_ENV].returncode not in (0, None):
        print(f'error: the environment exited with code {procs[NODE_ENV].returncode}; '
              f'see {logs / "starshade_env.log"}', file=sys.stderr)
    stats = json.loads(stats_path.read_text()) if stats_path.is_file() else {}
    if stats:
        startup = (latest['first_wall'] or wall0) - wall0
        loop = wall - startup
        stats.update(wall_s=loop, startup_s=startup, realtime_factor=stats['ticks'] / loop if loop > 0 else 0.0,
                     mode='dds', domain_id=domain,
                     peak_rss_total_mb=peak_rss, cpu_s_by_node=cpu,
                     restarts={n: r for n, r in restarts.items() if r})
    return stats, completed and bool(stats), interrupted


def _restore_params(estimate) -> dict[str, Any]:
    return {'restore.stamp_ns': int(estimate.stamp_ns), 'restore.position_m': estimate.position.tolist(),
            'restore.velocity_mps': estimate.velocity.tolist(),
            'restore.acceleration_mps2': estimate.acceleration.tolist(),
            'restore.covariance': estimate.covariance.ravel().tolist()}


def _rss_mb(pid: int) -> float:
    """Resident memory of one process (0 once it has exited)."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a live process (0 once it has been reaped)."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    except (OSError, IndexError, ValueError):
        return 0.0


def _our_nodes_in_domain(node, wait_s: float = 1.0) -> list[str]:
    import rclpy
    ours = set(ENTRY_POINTS)
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    return sorted(ours & set(node.get_node_names()))


def _wait(proc: subprocess.Popen, timeout: float) -> None:
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        pass


def _stop_all(procs: dict[str, subprocess.Popen]) -> None:
    """SIGINT everyone (the recorder closes its bag), then SIGKILL what is still alive."""
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    deadline = time.monotonic() + 10.0
    for p in procs.values():
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
