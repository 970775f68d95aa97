"""The live Foxglove view speaks the Foxglove WebSocket protocol: a plain WebSocket client (the
`websockets` package, not the SDK) sees every topic advertised with its ros2msg schema and cdr
encoding, subscribes to /truth/relative, and decodes the binary message frames with the advertised
schema text alone (rosbags parses it) back into the truth the bag holds — from the server alone,
and from a run's recorder, which serves the run from its own process. Nothing is forwarded to a
client before it subscribes."""
import asyncio
import contextlib
import json
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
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
UNWATCHED_LOG_TIME = 999
ROOT = Path(__file__).resolve().parents[3]
SERVER_START_TIMEOUT_S = 120.0      # generous: a loaded machine starts the composed graph slowly
RUN_TIMEOUT_S = 120.0
LIVE_FRAMES = 3         # frames the live client waits for before it interrupts the run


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


async def _watch_live_run(port: int, topic: str, run: subprocess.Popen) -> tuple[dict, list]:
    """Connect to a starting run's server (retrying until it is up), subscribe to `topic`, collect
    `LIVE_FRAMES` of its message frames (subscription id, log time, payload), then interrupt the
    run (SIGINT) and collect the frames served until the server closes."""
    deadline = time.monotonic() + SERVER_START_TIMEOUT_S
    while True:
        try:
            ws = await websockets.connect(f'ws://127.0.0.1:{port}', subprotocols=['foxglove.sdk.v1'])
            break
        except OSError:
            assert run.poll() is None and time.monotonic() < deadline, 'the run never served Foxglove'
            await asyncio.sleep(0.1)
    channels, frames = {}, []
    async with ws:
        while topic not in channels:
            msg = json.loads(await ws.recv())
            if msg['op'] == 'advertise':
                channels.update({c['topic']: c for c in msg['channels']})
        await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [{'id': 3, 'channelId': channels[topic]['id']}]}))
        with contextlib.suppress(websockets.ConnectionClosed):
            while True:     # the recorder stops its server when it closes the bag
                frame = await asyncio.wait_for(ws.recv(), timeout=RUN_TIMEOUT_S)
                if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                    sub_id, log_time = struct.unpack_from('<IQ', frame, 1)
                    frames.append((sub_id, log_time, frame[13:]))
                    if len(frames) == LIVE_FRAMES:
                        run.send_signal(signal.SIGINT)
    return channels, frames


@pytest.mark.parametrize('mode', [[], ['--composed']], ids=['process-per-node', 'composed'])
def test_the_recorder_serves_the_run_live(tmp_path, mode):
    """`run_formation.py [--composed] --foxglove PORT`: the recorder's server (in its own process,
    or in the composed run's one process; no bridge process) advertises every topic, and a client
    watching /truth/relative gets the bytes the bag holds, in order and without a gap, at the bag's
    log times (ROS time), decodable with the advertised schema alone. The run is long (real-time
    pacing) and the client interrupts it once it has seen `LIVE_FRAMES` frames, so however slowly
    the machine starts the graph or the client, the client subscribes before the run ends."""
    from domains import start_on_a_free_domain

    with socket.socket() as probe:      # a free port for the run's server
        probe.bind(('127.0.0.1', 0))
        port = probe.getsockname()[1]
    def serving(run: subprocess.Popen, timeout: float) -> None:
        """The composed run starts no process of its own: its server is the sign that it is up."""
        deadline = time.monotonic() + timeout
        while True:
            with contextlib.suppress(OSError), socket.create_connection(('127.0.0.1', port), timeout=1.0):
                return
            if run.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f'the run never served Foxglove (exit code {run.poll()})')
            time.sleep(0.1)

    run, _ = start_on_a_free_domain(lambda domain: subprocess.Popen(
        [sys.executable, str(ROOT / 'scripts' / 'run_formation.py'), *mode, '--realtime', '--no-progress',
         '--duration', '600', '--seed', '3', '--out', str(tmp_path / 'run'), '--domain-id', str(domain),
         '--foxglove', str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True),
        timeout=SERVER_START_TIMEOUT_S, started=serving)
    try:
        channels, frames = asyncio.run(_watch_live_run(port, '/truth/relative', run))
        _, err = run.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == 130, err       # interrupted by the client
    assert {t.name: t.type for t in ALL_TOPICS} == {topic: c['schemaName'] for topic, c in channels.items()}
    with open_bag(tmp_path / 'run' / 'bag') as bag:
        recorded = [(m.log_ns, bytes(m.data)) for m in bag.messages(['/truth/relative'])]
    served = [(log_time, payload) for _, log_time, payload in frames]
    # every message from the client's subscription until the server closed, as recorded
    assert len(served) >= LIVE_FRAMES and served[0] in recorded
    first = recorded.index(served[0])
    assert served == recorded[first:first + len(served)]
    assert {sub_id for sub_id, _, _ in frames} == {3}
    relative = channels['/truth/relative']
    store = _typestore_from_schema(relative['schemaName'], relative['schema'])
    for log_time, payload in served:
        stamp = store.deserialize_cdr(payload, relative['schemaName']).header.stamp
        assert stamp.sec * 10**9 + stamp.nanosec == log_time
