"""The Foxglove bridge speaks the Foxglove WebSocket protocol: a plain WebSocket client (the
`websockets` package, not the SDK) sees every topic advertised with its ros2msg schema and cdr
encoding, subscribes to /truth/relative, and decodes the binary message frames with the advertised
schema text alone (rosbags parses it) back into the truth the bag holds."""
import asyncio
import json
import struct

import websockets
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from starshade_msgs_py.topics import ALL_TOPICS
from starshade_sim.bag.reader import open_bag
from starshade_sim.live.foxglove_bridge import FoxgloveBridge
from starshade_sim.run.inprocess import run_inprocess
from starshade_sim.run.scenario import load_scenario
from starshade_sim.run.setup import prepare_run

SEPARATOR = '=' * 80 + '\n'
MESSAGE_DATA = 0x01     # server → client binary opcode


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
        await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [{'id': 7, 'channelId': relative['id']}]}))
        await asyncio.sleep(0.5)        # the server registers the subscription
        for k, raw in enumerate(truth):
            bridge.log('/truth/relative', raw, k * 10**9)
        frames = []
        while len(frames) < len(truth):
            frame = await asyncio.wait_for(ws.recv(), timeout=10)
            if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                sub_id, log_time = struct.unpack_from('<IQ', frame, 1)
                frames.append((sub_id, log_time, frame[13:]))
        return channels, frames


def test_bridge_serves_cdr_with_ros2msg_schemas(tmp_path):
    run_inprocess(prepare_run(load_scenario(), seed=3, duration_s=5), tmp_path / 'bag')
    with open_bag(tmp_path / 'bag') as bag:
        truth = [bytes(m.data) for m in bag.messages(['/truth/relative'])]
        expected = [bag.deserialize(raw, 'nav_msgs/msg/Odometry') for raw in truth]
    bridge = FoxgloveBridge(port=0)
    try:
        channels, frames = asyncio.run(_receive(bridge.port, bridge, truth))
    finally:
        bridge.close()
    assert {t.name: t.type for t in ALL_TOPICS} == {topic: c['schemaName'] for topic, c in channels.items()}
    assert all(c['encoding'] == 'cdr' and c['schemaEncoding'] == 'ros2msg' for c in channels.values())
    relative = channels['/truth/relative']
    store = _typestore_from_schema(relative['schemaName'], relative['schema'])
    assert [f[0] for f in frames] == [7] * len(truth) and [f[1] for f in frames] == [k * 10**9 for k in range(5)]
    assert [f[2] for f in frames] == truth                      # the bytes as published
    for (_, _, payload), want in zip(frames, expected):
        got = store.deserialize_cdr(payload, relative['schemaName'])
        assert (got.header.stamp.sec, got.header.frame_id) == (want.header.stamp.sec, want.header.frame_id)
        assert got.pose.pose.position.x == want.pose.pose.position.x
        assert got.pose.pose.position.z == want.pose.pose.position.z
