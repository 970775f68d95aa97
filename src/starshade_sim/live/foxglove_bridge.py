"""Live view in Foxglove (or Lichtblick): topics served over the Foxglove WebSocket protocol with
`foxglove-sdk`, the way a ROS 2 bridge serves them — one channel per topic, its schema the full
`ros2msg` definition of the type (the message and every type it uses, as rosbag2 stores it in an
mcap), message encoding `cdr`, and the CDR bytes exactly as published (no re-encoding).

This module is the server and its channels, with no ROS in it. Two programs feed it the raw bytes
they already hold: the recorder of a DDS run (`run_formation.py --foxglove [PORT]`; see
`starshade_sim.run.recorder`), which receives every topic for the bag anyway, so serving them
costs no extra DDS reader and no extra process, and `replay_bag.py --foxglove [PORT]`, which
serves the bag it replays. Open Foxglove, connect to `ws://localhost:PORT` and load
docs/foxglove/formation_layout.json.

Every topic is advertised from the start, but a message is handed to the server only while a
client is subscribed to its channel (`Channel.has_sinks`): with no client watching, a run pays one
check per message.
"""
from __future__ import annotations

from collections.abc import Iterable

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
        # Every channel before the server: a client never connects to a server with half its topics.
        self._channels = {
            topic: foxglove.Channel(topic, message_encoding='cdr', context=self._context,
                                    schema=foxglove.Schema(name=type_name, encoding='ros2msg',
                                                           data=ros2msg_schema(type_name).encode()))
            for topic, type_name in (topics if topics is not None else ((t.name, t.type) for t in ALL_TOPICS))}
        self._server = foxglove.start_server(name='starshade formation', host=host, port=port, context=self._context)

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return self._server.port

    def watched(self) -> frozenset[str]:
        """The topics a connected client is subscribed to (those `log` forwards)."""
        return frozenset(topic for topic, channel in self._channels.items() if channel.has_sinks())

    def log(self, topic: str, cdr: bytes, log_time_ns: int | None = None) -> None:
        """Forward one message of `topic` as published (CDR bytes) to the connected clients
        subscribed to it (nothing to do when there are none)."""
        channel = self._channels.get(topic)
        if channel is not None and channel.has_sinks():
            channel.log(bytes(cdr), log_time=log_time_ns)

    def close(self) -> None:
        """Stop the server."""
        self._server.stop()
