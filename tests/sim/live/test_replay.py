"""replay_bag republishes every recorded message with its original type (counted by a subscriber)."""
import subprocess
import sys
import time
from pathlib import Path

import synthbag
from domains import free_domain
from ros_helpers import ros_node

from starshade_sim.bag.reader import open_bag
from starshade_sim.live.echo import import_message

ROOT = Path(__file__).resolve().parents[3]


def _replay_and_count(bag, domain, topics_to_listen, extra_args, raw_topic=None):
    """Replay `bag` in a subprocess and collect what arrives per topic (deserialised), plus the
    serialized bytes of `raw_topic` from a second, raw subscription."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    qos = QoSProfile(depth=100000, reliability=ReliabilityPolicy.RELIABLE)
    got = {t: [] for t in topics_to_listen}
    raw = []
    with ros_node('replay_listener', domain) as (node, executor):
        for topic, type_name in topics_to_listen.items():
            node.create_subscription(import_message(type_name), topic, got[topic].append, qos)
        if raw_topic:
            node.create_subscription(import_message(topics_to_listen[raw_topic]), raw_topic, raw.append, qos, raw=True)
        proc = subprocess.Popen([sys.executable, str(ROOT / 'scripts' / 'replay_bag.py'), str(bag),
                                 '--domain-id', str(domain), '--rate', '0',
                                 '--wait-subscribers', str(len(topics_to_listen) + bool(raw_topic)), '--wait', '20',
                                 *extra_args],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
        end = time.monotonic() + 1.0            # drain what is still in flight
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        out, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
    return (got, out, raw) if raw_topic else (got, out)


def test_replay_every_message_with_its_type(tmp_path):
    run = synthbag.simulate(150)
    bag = synthbag.write_bag(run, tmp_path / 'bag')
    with open_bag(bag) as b:
        counts = dict(b.counts)
        first_truth = next(b.deserialize(m.data, m.msgtype) for m in b.messages(['/truth/relative']))
        recorded_bytes = [bytes(m.data) for m in b.messages(['/gnc/estimate'])]
    got, out, raw = _replay_and_count(bag, free_domain(), synthbag.TOPIC_TYPES, [], raw_topic='/gnc/estimate')
    assert raw == recorded_bytes            # the CDR bytes on the wire are the recorded ones
    assert {t: len(v) for t, v in got.items()} == counts
    for topic, type_name in synthbag.TOPIC_TYPES.items():
        assert all(type(m) is import_message(type_name) for m in got[topic])
    m0 = got['/truth/relative'][0]
    assert m0.pose.pose.position.x == first_truth.pose.pose.position.x
    assert m0.header.frame_id == 'formation'
    assert [m.clock.sec for m in got['/clock']] == list(range(150))
    assert 'synthesised' not in out


def test_replay_synthesises_clock(tmp_path):
    bag = synthbag.write_bag(synthbag.simulate(60), tmp_path / 'bag')
    listen = {'/truth/relative': 'nav_msgs/msg/Odometry', '/clock': 'rosgraph_msgs/msg/Clock'}
    got, out = _replay_and_count(bag, free_domain(), listen, ['--topics', '/truth/relative'])
    assert len(got['/truth/relative']) == 60
    # One /clock per distinct bag timestamp, from the bag's own log times.
    assert [m.clock.sec for m in got['/clock']] == list(range(60))
    assert 'synthesised' in out


def test_replay_unreadable_bag(tmp_path):
    res = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'replay_bag.py'), str(tmp_path / 'none')],
                         capture_output=True, text=True, timeout=30)
    assert res.returncode == 1 and 'Traceback' not in res.stderr
