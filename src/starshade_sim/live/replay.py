"""Publish a recorded bag back onto DDS, like `ros2 bag play` (not installable from PyPI).

The recorded CDR bytes are published as they are (`Publisher.publish(bytes)` → publish_raw),
on publishers of the original message classes (imported from the type names in the bag), so
the bytes on the wire are exactly those the graph once produced and any subscriber — echo,
Foxglove, our nodes with use_sim_time — sees the original types.

Pacing follows the bag's log timestamps divided by `--rate` (`--rate 0`: as fast as possible).
If the bag has no /clock (or it was filtered out with --topics), a rosgraph_msgs/Clock is
published each time the bag timestamp advances, so that sim-time consumers follow the replay.
The bag's stamps and log times are ROS time (the scenario's date) and are replayed unchanged.
With --loop the replay restarts from the beginning: /clock jumps back, and nodes with sim time
should be restarted (measured with the pip rclpy wheels: their sim-time timers re-arm on a
backwards jump of /clock).
"""
from __future__ import annotations

import argparse
import sys
import time
from typing import Any

import rclpy
from builtin_interfaces.msg import Time
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock

from starshade_msgs_py.stamps import NS_PER_S, split_ns
from starshade_ros.node import RELIABLE
from starshade_sim.bag.reader import BagError, open_bag
from starshade_sim.live.echo import import_message, set_domain
from starshade_sim.live.foxglove_bridge import DEFAULT_PORT, FoxgloveBridge

CLOCK_TOPIC = '/clock'


def _clock_bytes(log_ns: int) -> bytes:
    """A /clock at a bag log time: ROS time as recorded, like the messages it paces."""
    sec, nanosec = split_ns(log_ns)
    return serialize_message(Clock(clock=Time(sec=sec, nanosec=nanosec)))


def replay(bag_path: str, *, rate: float = 1.0, topics: list[str] | None = None, loop: bool = False,
           domain_id: int | None = None, wait_subscribers: int = 0, wait_s: float = 10.0,
           ack_timeout_s: float = 30.0, quiet: bool = False, foxglove_port: int | None = None) -> int:
    """Replay `bag_path`; returns the exit code (0 done or interrupted, 1 unreadable bag). With
    `foxglove_port`, the replayed messages are also served to Foxglove (see foxglove_bridge)."""
    if rate < 0:
        print('replay_bag: error: --rate must be >= 0', file=sys.stderr)
        return 1
    try:
        bag = open_bag(bag_path)
    except BagError as exc:
        print(f'replay_bag: error: {exc}', file=sys.stderr)
        return 1
    if bag.warning:
        print(f'replay_bag: warning: {bag.warning}', file=sys.stderr)
    selected = {t: ty for t, ty in bag.topics.items() if topics is None or t in topics}
    missing = sorted(set(topics or ()) - set(bag.topics))
    if missing:
        print(f'replay_bag: warning: not in the bag: {", ".join(missing)}', file=sys.stderr)
    if not selected:
        print('replay_bag: error: no topic to replay', file=sys.stderr)
        bag.close()
        return 1
    set_domain(domain_id)
    bridge = None
    rclpy.init()
    try:
        node = rclpy.create_node('starshade_bag_replay', enable_rosout=False, start_parameter_services=False)
        pubs: dict[str, Any] = {}
        for topic, type_name in selected.items():
            try:
                pubs[topic] = node.create_publisher(import_message(type_name), topic,
                                                    recorded_qos(bag.qos.get(topic)))
            except ValueError as exc:
                print(f'replay_bag: warning: skipping {topic}: {exc}', file=sys.stderr)
        synth_clock = CLOCK_TOPIC not in pubs
        if synth_clock:
            pubs[CLOCK_TOPIC] = node.create_publisher(Clock, CLOCK_TOPIC, RELIABLE)
        if foxglove_port is not None:
            bridge = FoxgloveBridge(foxglove_port, topics=[*selected.items(), (CLOCK_TOPIC, 'rosgraph_msgs/msg/Clock')])
            print(f'replay_bag: Foxglove: ws://localhost:{bridge.port}', file=sys.stderr, flush=True)
            pubs = {topic: _Tee(pub, topic, bridge) for topic, pub in pubs.items()}
        if wait_subscribers:
            _wait_for_subscribers(node, rclpy, pubs, wait_subscribers, wait_s)
        sent = 0
        while True:
            n = _play_once(bag, pubs, set(pubs) - ({CLOCK_TOPIC} if synth_clock else set()),
                           rate, synth_clock, rclpy.ok)
            if n is None:
                print('replay_bag: interrupted', file=sys.stderr)
                return 0
            sent += n
            if not loop:
                break
        if not quiet:
            print(f'replayed {sent} messages on {len(pubs)} topics'
                  f'{" (with a synthesised /clock)" if synth_clock else ""}')
        _wait_acked(pubs, ack_timeout_s)
        return 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        bag.close()
        if bridge is not None:
            bridge.close()
        rclpy.try_shutdown()


class _Tee:
    """A publisher that also hands each message, as the same bytes, to the Foxglove bridge."""

    def __init__(self, publisher: Any, topic: str, bridge: FoxgloveBridge):
        self.publisher, self.topic, self.bridge = publisher, topic, bridge

    def publish(self, raw: bytes) -> None:
        """Publish on DDS and forward to Foxglove."""
        self.publisher.publish(raw)
        self.bridge.log(self.topic, raw)

    def __getattr__(self, name: str) -> Any:     # matched-subscription counts, acks: the publisher's
        return getattr(self.publisher, name)


def recorded_qos(profile: Any) -> QoSProfile:
    """The rclpy profile of a recorded offered QoS profile (rosbags `Qos`), as `ros2 bag play`
    republishes; the graph's own profile when the bag has none (a recovered bag)."""
    if profile is None:
        return RELIABLE

    def duration(t) -> Duration:
        # rmw's "infinite" is what rclpy's default (0 = unspecified) means for a publisher.
        return Duration() if (t.sec, t.nsec) == (9223372036, 854775807) else Duration(seconds=t.sec, nanoseconds=t.nsec)
    return QoSProfile(history=HistoryPolicy(profile.history.value), depth=profile.depth or RELIABLE.depth,
                      reliability=ReliabilityPolicy(profile.reliability.value),
                      durability=DurabilityPolicy(profile.durability.value),
                      deadline=duration(profile.deadline), lifespan=duration(profile.lifespan),
                      liveliness=LivelinessPolicy(profile.liveliness.value),
                      liveliness_lease_duration=duration(profile.liveliness_lease_duration))


def _wait_acked(pubs, timeout_s: float) -> None:
    """Before the participant goes away, wait until every reliable reader acknowledged every
    sample. Measured here: a flat-out replay overruns a listener's receive buffers and the lost
    samples come back only through the reliable protocol's repairs (heartbeat period ~3 s), so
    exiting right after the last publish would lose them."""
    deadline = time.monotonic() + timeout_s
    for topic, pub in pubs.items():
        left = max(deadline - time.monotonic(), 0.0)
        if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * NS_PER_S))):
            print(f'replay_bag: warning: {topic}: not every subscriber acknowledged every message '
                  f'within {timeout_s:g} s', file=sys.stderr)


def _wait_for_subscribers(node, rclpy, pubs, n: int, wait_s: float) -> None:
    """Block until `n` subscriptions, summed over the replayed topics, have matched (or `wait_s`
    passed), so that listeners started just before the replay miss nothing of its beginning."""
    deadline = time.monotonic() + wait_s
    matched = 0
    while time.monotonic() < deadline:
        matched = sum(p.get_subscription_count() for p in pubs.values())
        if matched >= n:
            return
        rclpy.spin_once(node, timeout_sec=0.05)
    print(f'replay_bag: warning: {matched} of {n} subscriptions matched after {wait_s:g} s; playing anyway',
          file=sys.stderr)


def _play_once(bag, pubs, topics: set[str], rate: float, synth_clock: bool, ok) -> int | None:
    """One pass over the bag; the number of messages published, or None when `ok()` turned
    false (rclpy shut the context down on SIGINT/SIGTERM: publishing would raise)."""
    msgs = bag.messages(topics)
    if bag.kind != 'rosbag2':          # recovered storage comes in file order, not time order
        msgs = iter(sorted(msgs, key=lambda m: m.log_ns))
    sent = 0
    first_ns = last_clock = None
    wall0 = time.monotonic()
    for m in msgs:
        if first_ns is None:
            first_ns = m.log_ns
        if rate > 0:
            due = wall0 + (m.log_ns - first_ns) / NS_PER_S / rate
            while (delay := due - time.monotonic()) > 0 and ok():
                time.sleep(min(delay, 0.1))      # short naps: a signal is noticed at once
        if not ok():
            return None
        if synth_clock and m.log_ns != last_clock:
            pubs[CLOCK_TOPIC].publish(_clock_bytes(m.log_ns))
            last_clock = m.log_ns
            sent += 1
        pubs[m.topic].publish(bytes(m.data))
        sent += 1
    return sent


def main(argv: list[str] | None = None) -> int:
    """Command line of scripts/replay_bag.py."""
    ap = argparse.ArgumentParser(prog='replay_bag.py', description='Publish a recorded bag back onto DDS.')
    ap.add_argument('bag', help='rosbag2 directory (or a damaged one: what is readable is replayed)')
    ap.add_argument('--rate', type=float, default=1.0,
                    help='playback speed factor relative to the bag timestamps (default 1; 0 = as fast as possible)')
    ap.add_argument('--topics', nargs='+', default=None, help='replay only these topics')
    ap.add_argument('--loop', action='store_true', help='start over at the end, until Ctrl-C')
    ap.add_argument('--domain-id', type=int, default=None, help="ROS_DOMAIN_ID (default: the environment's, else 0)")
    ap.add_argument('--wait-subscribers', type=int, default=0, metavar='N',
                    help='before playing, wait until N subscriptions (summed over the replayed topics) '
                         'matched, at most --wait seconds')
    ap.add_argument('--wait', type=float, default=10.0, help='seconds --wait-subscribers waits at most (default 10)')
    ap.add_argument('--foxglove', type=int, nargs='?', const=DEFAULT_PORT, default=None, metavar='PORT',
                    help=f'also serve the replayed topics to Foxglove on ws://localhost:PORT (default {DEFAULT_PORT})')
    a = ap.parse_args(argv)
    return replay(a.bag, rate=a.rate, topics=a.topics, loop=a.loop, domain_id=a.domain_id,
                  wait_subscribers=a.wait_subscribers, wait_s=a.wait, foxglove_port=a.foxglove)


if __name__ == "__main__":     # python -m starshade_sim.live.replay (the docker image has no scripts/ venv)
    sys.exit(main())
