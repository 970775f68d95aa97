"""What serving Foxglove costs a DDS run (`scripts/bench.py --foxglove-overhead`): the same
process-per-node run without `--foxglove`, with it and no client, with a client watching the
shipped layout's topics, and with a client watching every topic, each repeated and interleaved
(so a change of the machine's load spreads over every variant). The client is a plain
WebSocket client speaking the Foxglove protocol on a thread of this process, so its own CPU is not
the run's; the run's CPU is user + system of run_formation.py and every process it started.
"""
from __future__ import annotations

import asyncio
import json
import re
import socket
import statistics
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from starshade_msgs_py.topics import ALL_TOPICS, NODE_RECORDER

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / 'docs' / 'foxglove' / 'formation_layout.json'
MESSAGE_DATA = 0x01         # Foxglove WebSocket protocol: server → client binary opcode
CONNECT_TIMEOUT_S = 300.0   # the run's start-up on a loaded machine


def layout_topics(layout: Path = LAYOUT) -> frozenset[str]:
    """The graph's topics the Foxglove layout's panels read."""
    named = set(re.findall(r'"(/[A-Za-z0-9_/]+)', layout.read_text()))
    return frozenset(t.name for t in ALL_TOPICS if t.name in named)


VARIANTS: tuple[tuple[str, bool, frozenset[str] | None], ...] = (
    # label, --foxglove, the topics a client watches (None: no client)
    ('no --foxglove', False, None),
    ('--foxglove, no client', True, None),
    ('--foxglove, client on the layout topics', True, layout_topics()),
    ('--foxglove, client on all topics', True, frozenset(t.name for t in ALL_TOPICS)),
)


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


class WatchingClient:
    """A Foxglove client on its own thread: connects to `ws://127.0.0.1:PORT` as soon as the
    server is up, subscribes to `topics` once they are advertised, and counts the message
    frames until the server closes (`frames` after `join`)."""

    def __init__(self, port: int, topics: frozenset[str]):
        self.port, self.topics = port, topics
        self.frames = 0
        self.error: str | None = None
        self._thread = threading.Thread(target=lambda: asyncio.run(self._watch()), daemon=True)
        self._thread.start()

    async def _watch(self) -> None:
        import websockets  # a test dependency: needed only when this benchmark runs
        from websockets.typing import Subprotocol
        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        while True:
            try:
                ws = await websockets.connect(f'ws://127.0.0.1:{self.port}', subprotocols=[Subprotocol('foxglove.sdk.v1')],
                                              max_size=None)
                break
            except OSError:
                if time.monotonic() > deadline:
                    self.error = 'never connected'
                    return
                await asyncio.sleep(0.1)
        async with ws:
            channels: dict[str, int] = {}
            try:
                while not self.topics <= set(channels):
                    msg = json.loads(await ws.recv())
                    if msg['op'] == 'advertise':
                        channels.update({c['topic']: c['id'] for c in msg['channels']})
                await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                    {'id': k, 'channelId': channels[t]} for k, t in enumerate(sorted(self.topics))]}))
                async for frame in ws:
                    if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                        self.frames += 1
            except websockets.ConnectionClosed:
                pass        # the recorder stops its server when it closes the bag

    def join(self, timeout_s: float = 30.0) -> None:
        """Wait for the server to close the connection."""
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            self.error = 'still connected after the run'


def _one_run(run_formation: Callable[[list[str]], tuple[dict, float, float, float]], base: list[str], out: Path,
             foxglove: bool, topics: frozenset[str] | None) -> dict[str, Any]:
    port = _free_port()
    client = WatchingClient(port, topics) if topics is not None else None
    summary, wall, cpu, _ = run_formation([*base, '--out', str(out), *(['--foxglove', str(port)] if foxglove else [])])
    if client is not None:
        client.join()
    if not summary.get('completed'):
        raise RuntimeError(f'{out}: the run did not complete: {summary.get("end_reason")}')
    by_node = summary.get('cpu_s_by_node', {})
    return {'cpu_s': cpu, 'loop_s': summary['wall_s'], 'wall_s': wall, 'recorder_cpu_s': by_node[NODE_RECORDER],
            'other_nodes_cpu_s': sum(v for n, v in by_node.items() if n != NODE_RECORDER),
            'frames': None if client is None else client.frames, 'client_error': None if client is None else client.error}


ODOMETRY_CDR_BYTES = 724      # a /truth/relative message (nav_msgs/Odometry) as the graph publishes it


def log_cost_us(messages: int = 20000) -> dict[str, float]:
    """What `FoxgloveBridge.log` costs the thread that calls it (the recorder's callback thread),
    in µs of that thread's CPU per message: on a channel nobody watches, and on one a client
    (a thread of this process) watches; and the share of the watched messages the client got."""
    from starshade_sim.live.foxglove_bridge import FoxgloveBridge  # foxglove-sdk is loaded only for this
    payload = bytes(ODOMETRY_CDR_BYTES)
    bridge = FoxgloveBridge(0)
    try:
        client = WatchingClient(bridge.port, frozenset({'/truth/relative'}))
        deadline = time.monotonic() + 30.0
        while '/truth/relative' not in bridge.watched() and time.monotonic() < deadline:
            time.sleep(0.05)
        out = {}
        for label, topic in (('unwatched channel', '/gnc/estimate'), ('watched channel', '/truth/relative')):
            t0 = time.thread_time()
            for k in range(messages):
                bridge.log(topic, payload, k)
            out[f'log(), {label} (µs per message)'] = (time.thread_time() - t0) / messages * 1e6
        time.sleep(1.0)      # the server's queue drains to the client
    finally:
        bridge.close()
    client.join()
    out['watched messages the client got (%)'] = 100.0 * client.frames / messages
    return out


def _recorder_share(run: dict[str, Any]) -> float:
    return run['recorder_cpu_s'] / run['other_nodes_cpu_s']


def foxglove_overhead(run_formation: Callable[[list[str]], tuple[dict, float, float, float]], out: Path,
                      duration_s: float, domain: int, repeats: int) -> list[str]:
    """Run every variant `repeats` times (interleaved) and return the report's lines.

    Parameters
    ----------
    run_formation
        Runs scripts/run_formation.py with the given flags; returns its summary, the command's
        wall time, the CPU of it and every process it started, and a peak RSS (bench.py's).
    out, duration_s, domain, repeats
        Where the runs go, their sim time, ROS domain, and how many of each variant.
    """
    base = ['--duration', str(int(duration_s)), '--seed', '1', '--domain-id', str(domain)]
    results: dict[str, list[dict[str, Any]]] = {label: [] for label, _, _ in VARIANTS}
    stamp = time.strftime('%H%M%S')
    for k in range(repeats):
        for v, (label, foxglove, topics) in enumerate(VARIANTS):
            results[label].append(_one_run(run_formation, base, out / f'{stamp}-foxglove-{v}-{k}', foxglove, topics))
            print(f'  {label}, run {k + 1}: {results[label][-1]}', file=sys.stderr, flush=True)
    return overhead_table(results, duration_s, repeats)


def overhead_table(results: dict[str, list[dict[str, Any]]], duration_s: float, repeats: int) -> list[str]:
    """The report's lines from each variant's runs (`_one_run`'s records, by variant label), with
    the cost of `FoxgloveBridge.log` measured now."""
    ref_cpu = statistics.mean(r['cpu_s'] for r in results[VARIANTS[0][0]])
    ref_loop = statistics.mean(r['loop_s'] for r in results[VARIANTS[0][0]])
    # Serving touches only the recorder. Its CPU beside the other nodes' (which load inflates as
    # much) is steadier than either on a shared machine: the share of it above the reference's,
    # times the other nodes' CPU, is what serving added to the run.
    ref_share = statistics.mean(_recorder_share(r) for r in results[VARIANTS[0][0]])
    lines = [f'\nFoxglove overhead: process-per-node DDS + bag, {duration_s:.0f} s of sim time, seed 1, '
             f'{repeats} runs each (interleaved); mean [min–max]',
             '| variant | CPU, all processes (s) | Δ CPU | loop wall (s) | Δ loop wall | command wall (s) '
             '| recorder CPU (s) | the other nodes\' CPU (s) | recorder ÷ other nodes | added by serving, '
             'load-normalised | frames to the client |',
             '|---|---|---|---|---|---|---|---|---|---|---|']

    def spread(values: list[float]) -> str:
        return f'{statistics.mean(values):.1f} [{min(values):.1f}–{max(values):.1f}]'

    def spread_pct(values: list[float]) -> str:
        return f'{100.0 * statistics.mean(values):.1f} % [{100.0 * min(values):.1f}–{100.0 * max(values):.1f}]'

    for label, _, topics in VARIANTS:
        rs = results[label]
        cpu, loop = [r['cpu_s'] for r in rs], [r['loop_s'] for r in rs]
        recorder = [r['recorder_cpu_s'] for r in rs]
        share = [_recorder_share(r) for r in rs]
        added = [(_recorder_share(r) - ref_share) * r['other_nodes_cpu_s'] / r['cpu_s'] for r in rs]
        frames = '–' if topics is None else ', '.join(
            f"{r['frames']}" + (f" ({r['client_error']})" if r['client_error'] else '') for r in rs)
        lines.append(f'| {label} | {spread(cpu)} | {100.0 * (statistics.mean(cpu) / ref_cpu - 1.0):+.1f} % '
                     f'| {spread(loop)} | {100.0 * (statistics.mean(loop) / ref_loop - 1.0):+.1f} % '
                     f"| {spread([r['wall_s'] for r in rs])} | {spread(recorder)} "
                     f"| {spread([r['other_nodes_cpu_s'] for r in rs])} | {spread_pct(share)} "
                     f"| {spread_pct(added)} of the run's CPU | {frames} |")
    lines.append('\nOn the recorder\'s callback thread (thread CPU; 724-byte messages, as /truth/relative):')
    lines += [f'  {k:<52}{v:8.2f}' for k, v in log_cost_us().items()]
    lines.append(f'(CPU: user + system of run_formation.py and every process it started, start-up included; loop '
                 f'wall: tick 0 to the last tick; Δ against "{VARIANTS[0][0]}"; a node\'s CPU: its last reading '
                 f'as the orchestrator samples it every 0.5 s. The client watching the layout '
                 f'reads {", ".join(sorted(layout_topics()))}.)')
    return lines

