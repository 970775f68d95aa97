"""The Foxglove bridge speaks the Foxglove WebSocket protocol: a plain WebSocket client (the
`websockets` package, not the SDK) sees every topic advertised with its ros2msg schema and cdr
encoding, subscribes to /truth/relative, and decodes the binary message frames with the advertised
schema text alone (rosbags parses it) back into the truth the bag holds. The bridge knows which
topics a client watches (its DDS side subscribes to those alone) and forwards nothing else."""
import asyncio
import json
import struct

import websockets
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from starshade_msgs_py.topics import ALL_TOPICS
from starshade_sim.bag.reader import open_bag
from starshade_sim.live.foxglove_bridge import FoxgloveBridge, _LiveSubscriptions
from starshade_sim.run.inprocess import run_inprocess
from starshade_sim.run.scenario import load_scenario
from starshade_sim.run.setup import prepare_run

SEPARATOR = '=' * 80 + '\n'
MESSAGE_DATA = 0x01     # server → client binary opcode
UNWATCHED_LOG_TIME = 999


class _FakeBridge:
    def __init__(self):
        self.topics = frozenset()

    def watched(self):
        return self.topics


class _FakeNode:
    """What the bridge's DDS side asks of an rclpy node: subscriptions made and destroyed."""

    def __init__(self):
        self.live = {}

    def create_subscription(self, cls, topic, callback, qos, raw=False):
        assert raw and topic not in self.live
        self.live[topic] = (cls, qos)
        return topic

    def destroy_subscription(self, handle):
        del self.live[handle]


def test_the_dds_side_subscribes_to_watched_topics_only():
    bridge, node = _FakeBridge(), _FakeNode()
    subs = _LiveSubscriptions(node, bridge, 'best effort', lambda type_name: type_name)
    seen = []
    for watched in ({'/truth/relative', '/diagnostics'}, {'/truth/relative', '/gnc/estimate'}, set()):
        bridge.topics = frozenset(watched)
        subs.sync()
        seen.append(dict(node.live))
    assert seen == [{'/truth/relative': ('nav_msgs/msg/Odometry', 'best effort'),
                     '/diagnostics': ('diagnostic_msgs/msg/DiagnosticArray', 'best effort')},
                    {'/truth/relative': ('nav_msgs/msg/Odometry', 'best effort'),
                     '/gnc/estimate': ('nav_msgs/msg/Odometry', 'best effort')},
                    {}]


def _typestore_from_schema(name: str, text: str):
    """A typestore knowing only what the advertised schema text defines."""
    store = get_typestore(Stores.EMPTY)
    sections = text.split(SEPARATOR)
    types = get_types_from_msg(sections[0], name)
    for section in sections[1:]:
        header, _, body = section.partition('\n')
        types.update(get_types_from_msg(body, header.removeprefix('MSG: ').strip()))
    store.register(types)
    return store


async def _receive(port: int, bridge: FoxgloveBridge, truth: list[bytes]):
    async with websockets.connect(f'ws://127.0.0.1:{port}', subprotocols=['foxglove.sdk.v1']) as ws:
        channels = {}
        while len(channels) < len(ALL_TOPICS):
            msg = json.loads(await ws.recv())
            if msg['op'] == 'advertise':
                channels.update({c['topic']: c for c in msg['channels']})
        relative = channels['/truth/relative']
        watched = [bridge.watched()]
        bridge.log('/truth/relative', truth[0], UNWATCHED_LOG_TIME)     # nobody subscribed yet: dropped
        await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [{'id': 7, 'channelId': relative['id']}]}))
        await asyncio.sleep(0.5)        # the server registers the subscription
        watched.append(bridge.watched())
        for k, raw in enumerate(truth):
            bridge.log('/truth/relative', raw, k * 10**9)
        frames = []
        while len(frames) < len(truth):
            frame = await asyncio.wait_for(ws.recv(), timeout=10)
            if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                sub_id, log_time = struct.unpack_from('<IQ', frame, 1)
                frames.append((sub_id, log_time, frame[13:]))
        await ws.send(json.dumps({'op': 'unsubscribe', 'subscriptionIds': [7]}))
        await asyncio.sleep(0.5)
        watched.append(bridge.watched())
        return channels, frames, watched


def test_bridge_serves_cdr_with_ros2msg_schemas(tmp_path):
    run_inprocess(prepare_run(load_scenario(), seed=3, duration_s=5), tmp_path / 'bag')
    with open_bag(tmp_path / 'bag') as bag:
        truth = [bytes(m.data) for m in bag.messages(['/truth/relative'])]
        expected = [bag.deserialize(raw, 'nav_msgs/msg/Odometry') for raw in truth]
    bridge = FoxgloveBridge(port=0)
    try:
        channels, frames, watched = asyncio.run(_receive(bridge.port, bridge, truth))
    finally:
        bridge.close()
    assert watched == [frozenset(), frozenset({'/truth/relative'}), frozenset()]
    assert {t.name: t.type for t in ALL_TOPICS} == {topic: c['schemaName'] for topic, c in channels.items()}
    assert all(c['encoding'] == 'cdr' and c['schemaEncoding'] == 'ros2msg' for c in channels.values())
    relative = channels['/truth/relative']
    store = _typestore_from_schema(relative['schemaName'], relative['schema'])
    # the message logged before the subscription never came
    assert [f[0] for f in frames] == [7] * len(truth) and [f[1] for f in frames] == [k * 10**9 for k in range(5)]
    assert [f[2] for f in frames] == truth                      # the bytes as published
    for (_, _, payload), want in zip(frames, expected):
        got = store.deserialize_cdr(payload, relative['schemaName'])
        assert (got.header.stamp.sec, got.header.frame_id) == (want.header.stamp.sec, want.header.frame_id)
        assert got.pose.pose.position.x == want.pose.pose.position.x
        assert got.pose.pose.position.z == want.pose.pose.position.z


def test_a_graph_publisher_has_no_extra_reader_until_a_client_watches(tmp_path):
    """The bridge process beside a publisher: no DDS reader of its topic until a client subscribes,
    one while it watches (the messages arrive), none once it unsubscribes; SIGTERM ends it."""
    import signal
    import subprocess
    import sys
    import time

    from domains import free_domain
    from nav_msgs.msg import Odometry
    from ros_helpers import ros_node

    from starshade_ros.node import RELIABLE
    domain = free_domain()
    bridge = subprocess.Popen([sys.executable, '-m', 'starshade_sim.live.foxglove_bridge', '--port', '0',
                               '--domain-id', str(domain)], stderr=subprocess.PIPE, text=True)
    try:
        port = int(bridge.stderr.readline().rsplit(':', 1)[1])
        with ros_node('truth_publisher', domain) as (node, executor):
            pub = node.create_publisher(Odometry, '/truth/relative', RELIABLE)

            def readers_after(wait_s, want):
                deadline = time.monotonic() + wait_s
                while pub.get_subscription_count() != want and time.monotonic() < deadline:
                    pub.publish(Odometry())
                    executor.spin_once(timeout_sec=0.05)
                return pub.get_subscription_count()

            async def watch():
                async with websockets.connect(f'ws://127.0.0.1:{port}', subprotocols=['foxglove.sdk.v1']) as ws:
                    channels = {}
                    while '/truth/relative' not in channels:
                        msg = json.loads(await ws.recv())
                        if msg['op'] == 'advertise':
                            channels.update({c['topic']: c for c in msg['channels']})
                    counts = [readers_after(2.0, 1)]       # connected, nothing watched: must stay 0
                    await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                        {'id': 1, 'channelId': channels['/truth/relative']['id']}]}))
                    counts.append(readers_after(20.0, 1))
                    pub.publish(Odometry())
                    frame = await asyncio.wait_for(ws.recv(), timeout=10)
                    await ws.send(json.dumps({'op': 'unsubscribe', 'subscriptionIds': [1]}))
                    counts.append(readers_after(20.0, 0))
                    return counts, frame
            counts, frame = asyncio.run(watch())
        assert counts == [0, 1, 0]
        assert isinstance(frame, bytes) and frame[0] == MESSAGE_DATA
        bridge.send_signal(signal.SIGTERM)
        assert bridge.wait(timeout=10) == 0
    finally:
        if bridge.poll() is None:
            bridge.kill()
            bridge.wait()
