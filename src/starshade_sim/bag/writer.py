"""rosbag2 writing with rosbags, shared by the DDS recorder and the in-process loop so that both
produce the same bag layout: one connection per topic of the contract, CDR payloads as published.

The bag is laid out as rosbag2 Jazzy writes it (see docs/bag_tools.md, side by side with a bag
rosbag2 wrote): every topic carries the offered QoS profile of its publisher (`GRAPH_QOS`, the
profile every node of the graph publishes with) and its type hash (RIHS01) — in metadata.yaml and,
for mcap, in each channel's metadata (`offered_qos_profiles`, `topic_type_hash`) — and the
metadata says `ros_distro: jazzy`. `ros2 bag play` and `replay_bag.py` then republish with the
graph's reliable, depth-1000 profile instead of falling back to the default.

A bag whose writer was killed continues in split files, as rosbag2's SequentialWriter splits a
bag: `continue_bag` seals what the dead writer left (its readable messages rewritten into the
closed file `<bag>_<n>.mcap`), and `BagWriter(path, split_index=n + 1)` writes the next one; the
last writer to close lists every file in metadata.yaml (`relative_file_paths`, and `files` with
each file's `starting_time`, `duration` and `message_count`). While a split writer is open its
file lives in `<bag>/<bag>_<n>/`; it moves up beside the others when closed.

Stamps and log times are ROS time (the scenario's UTC date); the bag records the ROS time of its
scenario epoch in metadata.yaml's `custom_data` (rosbag2's string map, read from metadata version
6 on) under `stamps.EPOCH_KEY`, so the bag tools can work in sim time (`BagReader.epoch_ns`).
"""
from __future__ import annotations

import contextlib
import itertools
import shutil
import sqlite3
import struct
from collections import defaultdict
from io import BytesIO
from pathlib import Path
from typing import Any

import yaml
from mcap.reader import make_reader
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import Channel, McapWriter, PendingChunk, write_channel, write_string
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.typesys import Stores, get_typestore

from starshade_msgs_py.stamps import EPOCH_KEY
from starshade_msgs_py.topics import ALL_TOPICS, QOS_DEPTH
from starshade_sim.bag.reader import iter_mcap

STORAGE = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
ROS_DISTRO = 'jazzy'
# rmw's "infinite" duration (deadline, lifespan, lease), as rosbag2 records a default profile.
_INFINITE = QosTime(9223372036, 854775807)
# The profile of every publisher of the graph (starshade_ros.node.RELIABLE): reliable, keep-last
# QOS_DEPTH, volatile, automatic liveliness.
GRAPH_QOS = Qos(QosHistory.KEEP_LAST, QOS_DEPTH, QosReliability.RELIABLE, QosDurability.VOLATILE, _INFINITE,
                _INFINITE, QosLiveliness.AUTOMATIC, _INFINITE, False)


# mcap records (opcode, record length, then the fields): a message (channel id, sequence, log time,
# publish time, then the data), the head of a chunk (start, end, uncompressed size, CRC 0, the
# compression's name length; then the name, the compressed size and the data) and the head of a
# message index (channel id, byte length of its (log time, offset) pairs).
_MESSAGE = struct.Struct('<BQHIQQ')
_MESSAGE_FIELDS = _MESSAGE.size - 9
_CHUNK_HEAD = struct.Struct('<BQQQQII')
_MESSAGE_INDEX_HEAD = struct.Struct('<BQHI')
_U64 = struct.Struct('<Q')
_CHUNK_BYTES = 2**20         # rosbags' chunk size: a chunk closes once it holds more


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

    def write(self, connection: Any, timestamp: int, data: bytes | memoryview) -> None:
        """Append a message record to the open chunk. The bytes are rosbags' own; the record is
        framed by one `struct` pack instead of six small writes (a 6 h in-process run writes
        260 000 messages)."""
        chunk = self.chunk
        bio = chunk.bio
        if timestamp < chunk.message_start_time:
            chunk.message_start_time = timestamp
            self.message_start_time = min(timestamp, self.message_start_time)
        if timestamp > chunk.message_end_time:
            chunk.message_end_time = timestamp
            self.message_end_time = max(timestamp, self.message_end_time)
        self.channel_stats[connection.id] += 1
        chunk.msgs[connection.id].append((timestamp, bio.tell()))
        bio.write(_MESSAGE.pack(0x05, _MESSAGE_FIELDS + len(data), connection.id, 0, timestamp, timestamp))
        bio.write(data)
        if bio.tell() > _CHUNK_BYTES:
            self.close_chunk()

    def close_chunk(self) -> None:
        """Write the open chunk, its message indices and (kept for the summary) its chunk index
        record: the bytes rosbags writes, each message index packed at once rather than two
        writes per message."""
        chunk = self.chunk
        raw = chunk.bio.getvalue()
        compressed = self.compressor(raw)
        compression = self.compression.encode()
        chunk_start = self.bio.tell()
        self.bio.write(_CHUNK_HEAD.pack(0x06, 40 + len(compression) + len(compressed), chunk.message_start_time,
                                        chunk.message_end_time, len(raw), 0, len(compression)))
        self.bio.write(compression)
        self.bio.write(_U64.pack(len(compressed)))
        self.bio.write(compressed)
        chunk_end = self.bio.tell()
        offsets = []
        for cid, msgs in chunk.msgs.items():
            offsets.append((cid, self.bio.tell()))
            entries = list(itertools.chain.from_iterable(msgs))
            self.bio.write(_MESSAGE_INDEX_HEAD.pack(0x07, 6 + 8 * len(entries), cid, 8 * len(entries)))
            self.bio.write(struct.pack(f'<{len(entries)}Q', *entries))
        index = BytesIO()
        index.write(struct.pack('<QQQQI', chunk.message_start_time, chunk.message_end_time, chunk_start,
                                chunk_end - chunk_start, 10 * len(offsets)))
        for cid, offset in offsets:
            index.write(struct.pack('<HQ', cid, offset))
        index.write(struct.pack('<QI', self.bio.tell() - chunk_end, len(compression)))
        index.write(compression)
        index.write(struct.pack('<QQ', len(compressed), len(raw)))
        self.chunks.append(index)
        self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))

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

    def write(self, connection: Any, timestamp: int, data: bytes | memoryview) -> None:
        """Hand one message to the storage and count it. rosbags' own `write` first searches the
        connection list for the connection (BagWriter only passes its own) and compresses per
        message in a mode BagWriter never sets."""
        assert self.storage is not None, 'the bag is not open'
        self.storage.write(connection, timestamp, data)
        self.counts[connection.id] += 1
        self.min_timestamp = min(self.min_timestamp, timestamp)
        self.max_timestamp = max(self.max_timestamp, timestamp)

    def close(self) -> None:
        super().close()
        self.metapath.write_text(_jazzy_metadata(self.metapath.read_text()))
        for db3 in self.path.glob('*.db3'):     # sqlite3 storage records the distro in a table
            with contextlib.closing(sqlite3.connect(db3)) as db, db:
                db.execute('UPDATE schema SET ros_distro = ?', (ROS_DISTRO,))


class BagWriter:
    """Open on construction, `write(topic, log_ns, cdr_bytes)`, `close()` (idempotent). Use it in a
    `with` block or close it in a `finally`: an unclosed mcap has no footer or metadata.yaml.
    `epoch_ns`: the ROS time of the run's scenario epoch, recorded in the bag's custom data.

    `split_index` n (mcap only) writes split file n of the existing bag at `path`, whose files
    0..n−1 are closed (`continue_bag`); closing it writes the metadata.yaml of the whole bag.
    None (default): a new bag of one file."""

    def __init__(self, path: str | Path, storage: str = 'mcap', *, epoch_ns: int, split_index: int | None = None):
        self.path = Path(path)
        self.split_index = split_index
        self.counts: dict[str, int] = {}
        if split_index is not None and storage != 'mcap':
            raise ValueError(f'split bags are written as mcap, not {storage}')
        if split_index is not None:
            # The closed files' metadata.yaml would hide the open one from every reader; without
            # it they read all files as a killed writer's (reader.open_bag) until this one closes.
            (self.path / 'metadata.yaml').unlink(missing_ok=True)
        self._writer = _JazzyWriter(self.path if split_index is None else split_staging(self.path, split_index),
                                    version=9, storage_plugin=STORAGE[storage])
        self._writer.set_custom_data(EPOCH_KEY, str(int(epoch_ns)))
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

    def write(self, topic: str, log_ns: int, raw: bytes) -> None:
        """Write one serialised message of `topic` at log time `log_ns` (ROS time)."""
        self._writer.write(self._connections[topic], int(log_ns), bytes(raw))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self) -> None:
        """Close the bag (idempotent)."""
        if self._open:
            self._open = False
            self._writer.close()
            if self.split_index is not None:
                _finish_split(self.path, self.split_index)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ----------------------------------------------------------------------------- split bags

def split_name(bag: Path, index: int) -> str:
    """rosbag2's name of storage file `index` of bag directory `bag`: `<bag>_<index>.mcap`."""
    return f'{bag.name}_{index}.mcap'


def split_staging(bag: Path, index: int) -> Path:
    """The directory in which split file `index` is written until it is closed."""
    return bag / f'{bag.name}_{index}'


def sealed_splits(bag: Path) -> list[Path]:
    """The closed split files of `bag`, in order (`<bag>_0.mcap`, `<bag>_1.mcap`, …)."""
    files: list[Path] = []
    while (bag / split_name(bag, len(files))).is_file():
        files.append(bag / split_name(bag, len(files)))
    return files


def continue_bag(bag: str | Path, epoch_ns: int) -> int:
    """Seal the storage file a killed writer left in `bag` and return the index of the next
    split file (0 when there is no bag yet: the new writer starts a plain one).

    The dead writer's file (`<bag>.mcap` of an unsplit bag, or the open split file in its staging
    directory) is read up to its last complete chunk and rewritten, log times kept, as the next
    closed `<bag>_<n>.mcap`; a file without a readable message becomes an empty split file.

    Parameters
    ----------
    bag : str or Path
        The bag directory.
    epoch_ns : int
        The run's epoch (ROS time of sim time 0), recorded in the sealed file's bag metadata.

    Returns
    -------
    int
        The split index for the next `BagWriter(bag, split_index=...)`; 0 also means that `bag`
        does not exist (the writer died before creating it): write a plain bag.
    """
    bag = Path(bag)
    if not bag.is_dir():
        return 0
    sealed = sealed_splits(bag)
    n = len(sealed)
    staging = split_staging(bag, n)
    dead = bag / f'{bag.name}.mcap' if n == 0 else staging / f'{staging.name}.mcap'
    if not dead.is_file():
        if n == 0 and not any(bag.iterdir()):
            bag.rmdir()         # killed before its storage file existed
            return 0
        if not n:
            raise ValueError(f'{bag}: neither an open storage file nor split files to continue')
        return n
    aside = bag / f'.{dead.name}.killed'
    dead.replace(aside)
    if staging.is_dir():
        shutil.rmtree(staging)
    messages = sorted(iter_mcap([aside], None), key=lambda m: m.log_ns)
    with BagWriter(bag, 'mcap', epoch_ns=epoch_ns, split_index=n) as writer:
        for m in messages:
            writer.write(m.topic, m.log_ns, m.data)
    aside.unlink()
    return n + 1


def _file_info(path: Path) -> tuple[dict[str, Any], dict[str, int]]:
    """rosbag2's `files` entry of one closed mcap file, and its message count per topic."""
    with open(path, 'rb') as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None and summary.statistics is not None, f'{path} is a closed mcap file'
    stats = summary.statistics
    by_topic: dict[str, int] = {}
    for channel_id, count in stats.channel_message_counts.items():
        topic = summary.channels[channel_id].topic
        by_topic[topic] = by_topic.get(topic, 0) + count
    start = stats.message_start_time if stats.message_count else _NO_MESSAGE
    duration = stats.message_end_time - stats.message_start_time if stats.message_count else 0
    return ({'path': path.name, 'starting_time': {'nanoseconds_since_epoch': start},
             'duration': {'nanoseconds': duration}, 'message_count': stats.message_count}, by_topic)


# rosbag2's starting time of a file without a message (SequentialWriter starts each file at the
# largest time point and lowers it with every message).
_NO_MESSAGE = 2**63 - 1


def _finish_split(bag: Path, index: int) -> None:
    """Move the closed split file `index` beside the others and write the metadata.yaml of the
    whole bag: the per-file entries and the totals rosbag2's SequentialWriter keeps."""
    staging = split_staging(bag, index)
    (staging / f'{staging.name}.mcap').replace(bag / split_name(bag, index))
    meta = yaml.safe_load((staging / 'metadata.yaml').read_text())
    shutil.rmtree(staging)
    files: list[dict[str, Any]] = []
    totals: dict[str, int] = {}
    for f in sealed_splits(bag):
        entry, by_topic = _file_info(f)
        files.append(entry)
        for topic, count in by_topic.items():
            totals[topic] = totals.get(topic, 0) + count
    info = meta['rosbag2_bagfile_information']
    starts = [f['starting_time']['nanoseconds_since_epoch'] for f in files if f['message_count']]
    ends = [f['starting_time']['nanoseconds_since_epoch'] + f['duration']['nanoseconds']
            for f in files if f['message_count']]
    info['relative_file_paths'] = [f['path'] for f in files]
    info['files'] = files
    info['message_count'] = sum(f['message_count'] for f in files)
    info['starting_time'] = {'nanoseconds_since_epoch': min(starts) if starts else _NO_MESSAGE}
    info['duration'] = {'nanoseconds': max(ends) - min(starts) if starts else 0}
    for t in info['topics_with_message_count']:
        t['message_count'] = totals.get(t['topic_metadata']['name'], 0)
    tmp = bag / 'metadata.yaml.tmp'
    tmp.write_text(yaml.safe_dump(meta, default_flow_style=False))
    tmp.replace(bag / 'metadata.yaml')
