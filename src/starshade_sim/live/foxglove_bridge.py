"""Live view in Foxglove (or Lichtblick): every topic of the graph served over the Foxglove
WebSocket protocol with `foxglove-sdk`, the way a ROS 2 bridge serves it — one channel per topic,
its schema the full `ros2msg` definition of the type (the message and every type it uses, as
rosbag2 stores it in an mcap), message encoding `cdr`, and the CDR bytes exactly as published (no
re-encoding: the bridge subscribes raw and forwards).

`run_formation.py --foxglove [PORT]` starts `python -m starshade_sim.live.foxglove_bridge` beside
a DDS graph; `replay_bag.py --foxglove [PORT]` serves the bag it replays. Open Foxglove, connect to
`ws://localhost:PORT` and load docs/foxglove/formation_layout.json.

What it costs the run: every topic is advertised from the start, but the bridge subscribes to a
topic on DDS only while a Foxglove client is subscribed to it (`ServerListener` callbacks), and
then best effort (keep-last 100): with no client watching, the graph's publishers have no extra
reader at all, and the bridge's process sleeps; a watched topic costs its publisher one
best-effort reader (no acknowledgements, no resends) and the bridge one raw callback per message.
"""
from __future__ import annotations

import argparse
import sys
import threading
from collections import Counter
from collections.abc import Callable, Iterable
from typing import Any

import foxglove
from foxglove.websocket import ChannelView, Client, ServerListener
from rosbags.typesys import Stores, get_typestore

from starshade_msgs_py.topics import ALL_TOPICS

DEFAULT_PORT = 8765
_TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def ros2msg_schema(type_name: str) -> str:
    """The full ros2msg definition of `type_name` (e.g. 'nav_msgs/msg/Odometry'): its own fields,
    then each type it uses after a `MSG: pkg/msg/Name` separator line."""
    text, _ = _TYPESTORE.generate_msgdef(type_name, ros_version=2)
    return text


class _Watchers(ServerListener):
    """The server's listener: how many clients are subscribed to each topic (the server calls it
    from its own thread)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._count: Counter[str] = Counter()

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        """A client subscribed to `channel`."""
        with self._lock:
            self._count[channel.topic] += 1

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        """A client unsubscribed from `channel` (or disconnected)."""
        with self._lock:
            self._count[channel.topic] -= 1

    def topics(self) -> frozenset[str]:
        """The topics at least one client is subscribed to."""
        with self._lock:
            return frozenset(t for t, n in self._count.items() if n > 0)


class FoxgloveBridge:
    """A Foxglove WebSocket server with one cdr channel per topic.

    Parameters
    ----------
    port : int
        TCP port (0: any free port; `port` then says which).
    host : str
        Interface to listen on.
    topics : iterable of (topic, type name)
        What to serve (default: every topic of the graph).
    """

    def __init__(self, port: int = DEFAULT_PORT, host: str = '127.0.0.1',
                 topics: Iterable[tuple[str, str]] | None = None):
        self._context = foxglove.Context()
        self._watchers = _Watchers()
        self._server = foxglove.start_server(name='starshade formation', host=host, port=port, context=self._context,
                                             server_listener=self._watchers)
        self._channels = {
            topic: foxglove.Channel(topic, message_encoding='cdr', context=self._context,
                                    schema=foxglove.Schema(name=type_name, encoding='ros2msg',
                                                           data=ros2msg_schema(type_name).encode()))
            for topic, type_name in (topics if topics is not None else ((t.name, t.type) for t in ALL_TOPICS))}

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return self._server.port

    def watched(self) -> frozenset[str]:
        """The topics a connected client is subscribed to (what is worth forwarding)."""
        return self._watchers.topics()

    def log(self, topic: str, cdr: bytes, log_time_ns: int | None = None) -> None:
        """Forward one message of `topic` as published (CDR bytes) to the connected clients
        subscribed to it (nothing to do when there are none)."""
        channel = self._channels.get(topic)
        if channel is not None and channel.has_sinks():
            channel.log(bytes(cdr), log_time=log_time_ns)

    def close(self) -> None:
        """Stop the server."""
        self._server.stop()


def _forwarder(bridge: FoxgloveBridge, topic: str) -> Callable[[bytes], None]:
    def forward(raw: bytes) -> None:
        bridge.log(topic, raw)
    return forward


class _LiveSubscriptions:
    """The bridge's DDS side: a raw best-effort subscription to each watched topic, made and
    dropped as clients come and go (`sync`, called from the thread that spins the node)."""

    def __init__(self, node: Any, bridge: FoxgloveBridge, qos: Any, message_class: Callable[[str], Any]):
        self._node, self._bridge, self._qos, self._message_class = node, bridge, qos, message_class
        self._types = {t.name: t.type for t in ALL_TOPICS}
        self._subscriptions: dict[str, Any] = {}

    def sync(self) -> None:
        """Subscribe to the newly watched topics, unsubscribe from those nobody watches any more."""
        watched = self._bridge.watched()
        for topic in sorted(watched - set(self._subscriptions)):
            self._subscriptions[topic] = self._node.create_subscription(
                self._message_class(self._types[topic]), topic, _forwarder(self._bridge, topic), self._qos, raw=True)
        for topic in sorted(set(self._subscriptions) - watched):
            self._node.destroy_subscription(self._subscriptions.pop(topic))


SYNC_PERIOD_S = 0.1     # how soon a client's new subscription reaches DDS


def main(argv: list[str] | None = None) -> int:
    """Serve a live DDS graph: subscribe raw to the topics clients watch, forward the bytes."""
    ap = argparse.ArgumentParser(prog='foxglove_bridge', description=__doc__.split('\n\n')[0])
    ap.add_argument('--port', type=int, default=DEFAULT_PORT)
    ap.add_argument('--domain-id', type=int, default=None)
    ap.add_argument('--node-name', default='starshade_foxglove_bridge',
                    help="the bridge's ROS node name (run_formation.py names it for its domain check)")
    args = ap.parse_args(argv)
    import rclpy  # noqa: PLC0415  (the server half above needs no ROS: replay_bag and tests use it)
    from rclpy.executors import ExternalShutdownException  # noqa: PLC0415
    from rclpy.experimental import EventsExecutor  # noqa: PLC0415
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: PLC0415

    from starshade_ros.node import message_class  # noqa: PLC0415
    from starshade_sim.live.echo import set_domain  # noqa: PLC0415
    set_domain(args.domain_id)
    rclpy.init()
    bridge = FoxgloveBridge(args.port)
    try:
        node = rclpy.create_node(args.node_name, enable_rosout=False, start_parameter_services=False)
        # Best effort: a view may drop a sample, but the graph's publishers never wait for (or
        # resend to) the bridge, so it costs the lockstep as little as one more reader can.
        view = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
        subscriptions = _LiveSubscriptions(node, bridge, view, message_class)
        executor = EventsExecutor()      # the fastest rclpy executor here, as the nodes use
        executor.add_node(node)
        print(f'foxglove bridge: ws://localhost:{bridge.port}', file=sys.stderr, flush=True)
        while rclpy.ok():
            subscriptions.sync()
            executor.spin_once(timeout_sec=SYNC_PERIOD_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        bridge.close()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
