#!/usr/bin/env python3
"""Inject rogue messages into a running formation graph (fault-injection testing).

    python scripts/inject_fault.py --topic /sensors/shear --kind nan --count 3 --domain-id 42

Follows /clock on the run's ROS domain and, from --start-tick on, publishes one rogue message every
--every ticks: --count messages of each --kind (comma-separated kinds are interleaved).
Kinds: /sensors/shear, /sensors/range: nan inf neg_inf huge wrong_frame future past duplicate;
/gnc/delta_v_cmd: nan inf huge future; /gnc/thruster_cmd: nan inf negative huge wrong_length.
Prints one JSON line per message sent ({"tick_s", "kind", "stamp_ns"}). Exit 0 when all were sent,
1 when no run was found within --wait seconds, 2 for bad flags.
"""
import sys

import _bootstrap

_bootstrap.ensure_venv()

import argparse

from starshade_msgs_py import jsonio
from starshade_sim.live.faults import KINDS, FaultError, RoguePublisher, check_kinds


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='inject_fault.py', description=__doc__.split('\n\n')[0])
    ap.add_argument('--topic', required=True, choices=sorted(KINDS))
    ap.add_argument('--kind', required=True, help='fault kind(s), comma-separated')
    ap.add_argument('--count', type=int, default=1, help='messages of each kind')
    ap.add_argument('--domain-id', type=int, required=True, help="the run's ROS_DOMAIN_ID")
    ap.add_argument('--start-tick', type=int, default=30, help='first sim second to inject at')
    ap.add_argument('--every', type=int, default=5, help='ticks between rogue messages (their mean with --seed)')
    ap.add_argument('--seed', type=int, default=None,
                    help='random gaps between rogue messages (uniform 1 .. 2*every-1 ticks) drawn from this seed')
    ap.add_argument('--wait', type=float, default=120.0, help='seconds to wait for a running graph')
    args = ap.parse_args(argv)
    kinds = [k for k in args.kind.split(',') if k]
    try:
        check_kinds(args.topic, kinds)
        if args.count < 1 or args.every < 1 or not 0 <= args.domain_id <= 232:
            raise FaultError('--count and --every must be >= 1, --domain-id 0..232')
    except FaultError as e:
        print(f'error: {e}', file=sys.stderr)
        return 2
    rogue = RoguePublisher(args.topic, kinds, args.count, args.start_tick, args.every, args.domain_id, args.seed)
    try:
        sent = rogue.run(wait_s=args.wait)
    except FaultError as e:
        print(f'error: {e}', file=sys.stderr)
        return 1
    for s in sent:
        print(jsonio.dumps({'tick_s': s.tick_ns / 1e9, 'kind': s.kind, 'stamp_ns': s.stamp_ns}), flush=True)
    return 0 if len(sent) == args.count * len(kinds) else 1


if __name__ == '__main__':
    sys.exit(main())
