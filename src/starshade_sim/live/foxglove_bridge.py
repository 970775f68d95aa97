"""Live view in Foxglove (or Lichtblick): every topic of the graph served over the Foxglove
WebSocket protocol with `foxglove-sdk`, the way a ROS 2 bridge serves it — one channel per topic,
its schema the full `ros2msg` definition of the type (the message and every type it uses, as
rosbag2 stores it in an mcap), message encoding `cdr`, and the CDR bytes exactly as published (no
re-encoding: the bridge subscribes raw and forwards).

`run_formation.py --foxglove [PORT]` starts `python -m starshade_sim.live.foxglove_bridge` beside
a DDS graph; `replay_bag.py --foxglove [PORT]` serves the bag it replays. Open Foxglove, connect to
`ws://localhost:PORT` and load docs/foxglove/formation_layout.json.
"""
from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterable

import foxglove
from rosbags.typesys import Stores, get_typestore

from starshade_msgs_py.topics import ALL_TOPICS

DEFAULT_PORT = 8765
_TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def ros2msg_schema(type_name: str) -> str:
    """The full ros2msg definition of `type_name` (e.g. 'nav_msgs/msg/Odometry'): its own fields,
    then each type it uses after a `MSG: pkg/msg/Name` separator line."""
    text, _ = _TYPESTORE.generate_msgdef(type_name, ros_version=2)
    return text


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
        self._server = foxglove.start_server(name='starshade formation', host=host, port=port, context=self._context)
        self._channels = {
            topic: foxglove.Channel(topic, message_encoding='cdr', context=self._context,
                                    schema=foxglove.Schema(name=type_name, encoding='ros2msg',
                                                           data=ros2msg_schema(type_name).encode()))
            for topic, type_name in (topics if topics is not None else ((t.name, t.type) for t in ALL_TOPICS))}

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return self._server.port

    def log(self, topic: str, cdr: bytes, log_time_ns: int | None = None) -> None:
        """Forward one message of `topic` as published (CDR bytes) to the connected clients."""
        channel = self._channels.get(topic)
        if channel is not None:
            channel.log(bytes(cdr), log_time=log_time_ns)

    def close(self) -> None:
        """Stop the server."""
        self._server.stop()


def _forwarder(bridge: FoxgloveBridge, topic: str) -> Callable[[bytes], None]:
    def forward(raw: bytes) -> None:
        bridge.log(topic, raw)
    return forward


def main(argv: list[str] | None = None) -> int:
    """Serve a live DDS graph: subscribe raw to every topic on the domain, forward the bytes."""
    ap = argparse.ArgumentParser(prog='foxglove_bridge', description=__doc__.split('\n\n')[0])
    ap.add_argument('--port', type=int, default=DEFAULT_PORT)
    ap.add_argument('--domain-id', type=int, default=None)
    ap.add_argument('--node-name', default='starshade_foxglove_bridge',
                    help="the bridge's ROS node name (run_formation.py names it for its domain check)")
    args = ap.parse_args(argv)
    import rclpy  # noqa: PLC0415  (the server half above needs no ROS: replay_bag and tests use it)
    from rclpy.executors import ExternalShutdownException  # noqa: PLC0415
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
        for t in ALL_TOPICS:
            node.create_subscription(message_class(t.type), t.name, _forwarder(bridge, t.name), view, raw=True)
        print(f'foxglove bridge: ws://localhost:{bridge.port}', file=sys.stderr, flush=True)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        bridge.close()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
