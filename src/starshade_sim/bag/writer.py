"""rosbag2 writing with rosbags, shared by the DDS recorder and the in-process loop so that both
produce the same bag layout: one connection per topic of the contract, CDR payloads as published."""
from __future__ import annotations

from pathlib import Path

from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from starshade_msgs_py.topics import ALL_TOPICS

STORAGE = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}


class BagWriter:
    """Open on construction, `write(topic, t_ns, cdr_bytes)`, `close()` (idempotent). Use it in a
    `with` block or close it in a `finally`: an unclosed mcap has no footer or metadata.yaml."""

    def __init__(self, path: str | Path, storage: str = 'mcap'):
        self.path = Path(path)
        self.counts: dict[str, int] = {}
        self._writer = Writer(self.path, version=9, storage_plugin=STORAGE[storage])
        if storage == 'mcap':
            # zstd inside each mcap chunk (the format's own compression, read by every mcap
            # reader): the covariance-heavy messages shrink ~5x, and a chunk stays independently
            # readable, so a killed writer still loses only its last chunk.
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        typestore = get_typestore(Stores.ROS2_JAZZY)
        self._connections = {t.name: self._writer.add_connection(t.name, t.type, typestore=typestore)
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
