#!/usr/bin/env python3
"""The in-run floor of a process-per-node graph: a bare ring of rclpy processes (6 by default)
passing one small message (geometry_msgs/Vector3Stamped) around per cycle, with the graph's QoS
(reliable, keep-last 1000, volatile) and the graph's executor (EventsExecutor), for as many cycles
as a run has ticks. A lockstep tick of the graph is at least such a cycle: five sequential hops
through separate processes and back to the environment. Prints wall and CPU time of the cycles.

    python scripts/bench_ring.py [--cycles 21600] [--members 6] [--domain-id 43]
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time

import _bootstrap

_bootstrap.ensure_venv()

from starshade_msgs_py import jsonio

_PROBE, _STOP = -1, -2          # sequence numbers that are not cycles
_PROBE_PERIOD_S = 0.2


def _member(index: int, members: int, cycles: int) -> int:
    """One process of the ring: forward what arrives on /ring/hop<index> to /ring/hop<index+1>; member 0
    closes the ring, counts the cycles and prints the wall and CPU time of the cycles as JSON."""
    import rclpy  # the parent process needs no ROS
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor

    from starshade_ros.node import RELIABLE

    rclpy.init()
    node = rclpy.create_node(f'bench_ring_{index}')
    out = node.create_publisher(Vector3Stamped, f'/ring/hop{(index + 1) % members}', RELIABLE)
    state = {'done': False, 'started': None}
    msg = Vector3Stamped()

    def send(seq: int) -> None:
        msg.vector.x = float(seq)
        out.publish(msg)

    def forward(m: Vector3Stamped) -> None:
        if state['started'] is None and m.vector.x >= 0:
            state['started'] = (time.perf_counter(), time.process_time())
        out.publish(m)
        if m.vector.x == _STOP:
            state['done'] = True

    def close_ring(m: Vector3Stamped) -> None:
        seq = int(m.vector.x)
        if seq == _PROBE and state['started'] is None:      # the ring is connected: start
            state['started'] = (time.perf_counter(), time.process_time())
            send(0)
        elif seq >= 0 and seq + 1 < cycles:
            send(seq + 1)
        elif seq >= 0:
            state['wall_s'] = time.perf_counter() - state['started'][0]
            state['cpu_s'] = time.process_time() - state['started'][1]
            send(_STOP)
        elif seq == _STOP:
            state['done'] = True

    node.create_subscription(Vector3Stamped, f'/ring/hop{index}', close_ring if index == 0 else forward, RELIABLE)
    if index == 0:
        # A probe goes round until every link is matched (an unmatched hop drops it: volatile).
        node.create_timer(_PROBE_PERIOD_S, lambda: state['started'] is None and send(_PROBE))
    executor = EventsExecutor()
    executor.add_node(node)
    try:
        while not state['done']:
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    started = state['started'] or (time.perf_counter(), time.process_time())
    report = {'member': index, 'cpu_s': state.get('cpu_s', time.process_time() - started[1]),
              'peak_rss_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}
    if index == 0:
        report['wall_s'] = state['wall_s']
    print(jsonio.dumps(report), flush=True)
    return 0


def run_ring(cycles: int = 21600, members: int = 6, domain: int = 43, timeout_s: float = 3600.0) -> dict[str, float]:
    """Run the ring as `members` processes on ROS domain `domain` for `cycles` cycles.

    Parameters
    ----------
    cycles : int
        Messages sent round the whole ring (one per tick of a run of that many seconds).
    members : int
        Processes in the ring.
    domain : int
        ROS_DOMAIN_ID of the ring (keep it apart from any running graph).
    timeout_s : float
        Wall time after which the ring is stopped and an error raised.

    Returns
    -------
    dict
        ``wall_s`` (the cycles, measured by member 0), ``cpu_s`` (CPU of every member during the
        cycles), ``cpu_total_s`` (CPU of every member process, start-up included),
        ``us_per_cycle`` and ``peak_rss_mb`` (the members together).
    """
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    procs = [subprocess.Popen([sys.executable, __file__, '--member', str(i), '--members', str(members),
                               '--cycles', str(cycles)], env=env, stdout=subprocess.PIPE, text=True)
             for i in range(members)]
    try:
        outputs = [p.communicate(timeout=timeout_s)[0] for p in procs]
    except subprocess.TimeoutExpired:
        raise RuntimeError(f'the ring did not finish {cycles} cycles in {timeout_s:.0f} s') from None
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    if any(p.returncode != 0 for p in procs):
        raise RuntimeError(f'ring members exited with {[p.returncode for p in procs]}')
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    reports = [jsonio.loads(o.strip().splitlines()[-1]) for o in outputs]
    wall = reports[0]['wall_s']
    return {'wall_s': wall, 'cpu_s': sum(r['cpu_s'] for r in reports),
            'cpu_total_s': (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
            'us_per_cycle': wall / cycles * 1e6, 'peak_rss_mb': sum(r['peak_rss_mb'] for r in reports)}


def main() -> int:
    """Command line entry point (also each member's, with --member)."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--cycles', type=int, default=21600, help='cycles round the ring (default: the ticks of 6 h)')
    ap.add_argument('--members', type=int, default=6, help='processes in the ring')
    ap.add_argument('--domain-id', type=int, default=43)
    ap.add_argument('--member', type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.member is not None:
        return _member(args.member, args.members, args.cycles)
    r = run_ring(args.cycles, args.members, args.domain_id)
    print(f"{args.members}-process ring, {args.cycles} cycles: {r['wall_s']:.1f} s wall "
          f"({r['us_per_cycle']:.0f} µs per cycle), CPU {r['cpu_s']:.1f} s in the cycles, "
          f"{r['cpu_total_s']:.1f} s with start-up")
    return 0


if __name__ == '__main__':
    sys.exit(main())
