#!/usr/bin/env python3
"""CPU cost per received message of a graph node's input (`GraphNode.sub`: the message taken with
its publisher's GID and checked against the contract) against rclpy's own subscription, on the
EventsExecutor every node runs. CPU time (time.process_time) per message of the spin that receives
a burst of messages already sent, and of publishing and receiving them one at a time (as in the
lockstep; the publisher's share is the same for every variant); the median of --repeat rounds.
Prints one JSON object.

    python scripts/bench_take.py [--messages 1000] [--repeat 7] [--domain-id 98]
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'src'))


def main(argv: list[str] | None = None) -> int:
    """Measure and print; exit 0."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--messages', type=int, default=1000, help='messages per burst (at most the QoS depth, 1000)')
    ap.add_argument('--repeat', type=int, default=7, help='bursts per variant')
    ap.add_argument('--domain-id', type=int, default=98)
    args = ap.parse_args(argv)

    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.experimental import EventsExecutor

    from starshade_msgs_py.topics import NODE_ESTIMATOR, NODE_SHEAR
    from starshade_ros.node import RELIABLE, GraphNode

    rclpy.init(domain_id=args.domain_id)
    sensor = rclpy.create_node(NODE_SHEAR, enable_rosout=False, start_parameter_services=False)
    pub = sensor.create_publisher(PoseWithCovarianceStamped, '/sensors/shear', RELIABLE)
    received = [0]

    def count(_msg) -> None:
        received[0] += 1

    # each on /sensors/shear, the topic the contract gives shear_sensor
    variants = {
        'rclpy_subscription': lambda n: n.create_subscription(PoseWithCovarianceStamped, '/sensors/shear', count,
                                                              RELIABLE),
        'rclpy_subscription_raw': lambda n: n.create_subscription(PoseWithCovarianceStamped, '/sensors/shear',
                                                                  count, RELIABLE, raw=True),
        'checked_input': lambda n: n.sub('/sensors/shear', count, defer=False),
        'checked_input_raw': lambda n: n.sub('/sensors/shear', count, raw=True, defer=False),
    }
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = 'formation'
    result: dict[str, float] = {}
    for name, subscribe in variants.items():
        listener = GraphNode(NODE_ESTIMATOR, ())
        subscribe(listener)
        executor = EventsExecutor()
        executor.add_node(listener)
        executor.add_node(sensor)
        deadline = time.monotonic() + 20
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        burst, one_by_one = [], []
        for _ in range(args.repeat):
            received[0] = 0
            for _ in range(args.messages):
                pub.publish(msg)
            time.sleep(0.2)                       # delivered into the reader's history
            t0 = time.process_time()
            while received[0] < args.messages:
                executor.spin_once(timeout_sec=1.0)
            burst.append((time.process_time() - t0) / args.messages)
            # as in the lockstep: one message at a time, spun like run_node until it is handled
            received[0] = 0
            t0 = time.process_time()
            for i in range(args.messages):
                pub.publish(msg)
                while received[0] <= i:
                    executor.spin_once(timeout_sec=1.0)
            one_by_one.append((time.process_time() - t0) / args.messages)
        result[f'{name}_burst_us'] = round(statistics.median(burst) * 1e6, 2)
        result[f'{name}_one_by_one_us'] = round(statistics.median(one_by_one) * 1e6, 2)
        executor.shutdown()
        listener.destroy_node()
        deadline = time.monotonic() + 20
        while pub.get_subscription_count() > 0 and time.monotonic() < deadline:
            time.sleep(0.05)
    print(json.dumps({'messages': args.messages, 'repeat': args.repeat, **result}))
    sensor.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
