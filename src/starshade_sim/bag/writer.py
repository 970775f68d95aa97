"""rosbag2 writing with rosbags, shared by the DDS recorder and the in-process loop so that both
produce the same bag layout: one connection per topic of the contract, CDR payloads as published.

The bag is laid out as rosbag2 Jazzy writes it (see docs/bag_tools.md, side by side with a bag
rosbag2 wrote): every topic carries the offered QoS profile of its publisher (`GRAPH_QOS`, the
profile every node of the graph publishes with) and its type hash (RIHS01) — in metadata.yaml and,
for mcap, in each channel's metadata (`offered_qos_profiles`, `topic_type_hash`) — and the
metadata says `ros_distro: jazzy`. `ros2 bag play` and `replay_bag.py` then republish with the
graph's reliable, depth-1000 profile instead of falling back to the default.
"""
from __future__ import annotations

import contextlib
import sqlite3
from io import BytesIO
from pathlib import Path
from typing import Any

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import Channel, McapWriter, write_channel, write_string
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.typesys import Stores, get_typestore

from starshade_msgs_py.topics import ALL_TOPICS, QOS_DEPTH

STORAGE = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
ROS_DISTRO = 'jazzy'
# rmw's "infinite" duration (deadline, lifespan, lease), as rosbag2 records a default profile.
_INFINITE = QosTime(9223372036, 854775807)
# The profile of every publisher of the graph (starshade_ros.node.RELIABLE): reliable, keep-last
# QOS_DEPTH, volatile, automatic liveliness.
GRAPH_QOS = Qos(QosHistory.KEEP_LAST, QOS_DEPTH, QosReliability.RELIABLE, QosDurability.VOLATILE, _INFINITE,
                _INFINITE, QosLiveliness.AUTOMATIC, _INFINITE, False)


def _jazzy_metadata(metadata: str) -> str:
    # rosbags names itself as the distro; the bag is read and played by Jazzy's rosbag2.
    return metadata.replace('ros_distro: rosbags', f'ros_distro: {ROS_DISTRO}')


class _JazzyMcapWriter(McapWriter):
    """mcap storage whose channels carry rosbag2 Jazzy's metadata: the offered QoS profiles and
    the topic type hash."""

    def add_connection(self, connection: Any, offered_qos_profiles: str) -> None:
        """Add a channel with `offered_qos_profiles` and `topic_type_hash` metadata."""
        metadata = BytesIO()
        for key, value in (('offered_qos_profiles', offered_qos_profiles), ('topic_type_hash', connection.digest)):
            write_string(metadata, key)
            write_string(metadata, value)
        self.channels.append(Channel(connection.id, connection.msgtype, connection.topic,
                                     connection.ext.serialization_format, metadata.getvalue()))
        self.channel_stats[connection.id] = 0
        write_channel(self.chunk.bio, self.channels[-1], self.schemas)

    def close(self, version: int, metadata: str) -> None:
        """Close, with the distro rosbag2 Jazzy records."""
        super().close(version, _jazzy_metadata(metadata))


class _JazzySqlite3Writer(Sqlite3Writer):
    """sqlite3 storage whose embedded metadata records the Jazzy distro."""

    def close(self, version: int, metadata: str) -> None:
        """Close, with the distro rosbag2 Jazzy records."""
        super().close(version, _jazzy_metadata(metadata))


class _JazzyWriter(Writer):
    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.STORAGE_PLUGINS = {**self.STORAGE_PLUGINS, StoragePlugin.MCAP: _JazzyMcapWriter,
                                StoragePlugin.SQLITE3: _JazzySqlite3Writer}

    def close(self) -> None:
        super().close()
        self.metapath.write_text(_jazzy_metadata(self.metapath.read_text()))
        for db3 in self.path.glob('*.db3'):     # sqlite3 storage records the distro in a table
            with contextlib.closing(sqlite3.connect(db3)) as db, db:
                db.execute('UPDATE schema SET ros_distro = ?', (ROS_DISTRO,))


class BagWriter:
    """Open on construction, `write(topic, t_ns, cdr_bytes)`, `close()` (idempotent). Use it in a
    `with` block or close it in a `finally`: an unclosed mcap has no footer or metadata.yaml."""

    def __init__(self, path: str | Path, storage: str = 'mcap'):
        self.path = Path(path)
        self.counts: dict[str, int] = {}
        self._writer = _JazzyWriter(self.path, version=9, storage_plugin=STORAGE[storage])
        if storage == 'mcap':
            # zstd inside each mcap chunk (the format's own compression, read by every mcap
            # reader): the covariance-heavy messages shrink ~5x, and a chunk stays independently
            # readable, so a killed writer still loses only its last chunk.
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        typestore = get_typestore(Stores.ROS2_JAZZY)
        self._connections = {t.name: self._writer.add_connection(t.name, t.type, typestore=typestore,
                                                                 offered_qos_profiles=[GRAPH_QOS])
                             for t in ALL_TOPICS}
        self._open = True
    def write(self, topic: str, t_ns: int, raw: bytes) -> None:
        """Write one serialised message of `topic` at log time `t_ns`."""
        self._writer.write(self._connections[topic], int(t_ns), bytes(raw))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self) -> None:
        """Close the bag (idempotent)."""
        if self._open:
            self._open = False
            self._writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
