"""Read any bag the project writes, including the remains of a killed recorder.

Supported inputs (all without a ROS install, with rosbags and the `mcap` package):
- a rosbag2 directory (metadata.yaml + mcap or sqlite3 storage) — read with rosbags' AnyReader;
- a rosbag2 directory without metadata.yaml, or a single `.mcap` file whose writer was killed
  (no summary section, no footer) — the `mcap` package's NonSeekingReader reads the records
  front to back and stops at the first incomplete one, so everything but the last buffered chunk
  is recovered; the CDR payloads are then deserialised with the rosbags Jazzy typestore;
- a `.db3` file or an sqlite3 bag directory without metadata.yaml — read straight from its
  `topics`/`messages` tables.

Stamps and log times in a bag are ROS time; `BagReader.epoch_ns` is the ROS time of the run's
scenario epoch, which every consumer subtracts to work in sim time (the decoders of
`starshade_msgs_py.decode` and `decode_columns` take it): from metadata.yaml's custom data
(`stamps.EPOCH_KEY`), else the rosbag2 metadata record inside an mcap file that was closed, else
the `epoch_ros_ns` in the `params.yaml` of the run directory holding the bag (a killed recorder's
bag has neither of the others), else 0 — a bag from before the epoch was recorded, whose stamps
are sim time.

Whenever a fallback was used the reader carries a one-line `warning`. Anything unreadable
raises `BagError` with a one-line message: front ends print it and exit 1, never a traceback.

`recover(src, dst)` rewrites whatever is readable into a proper rosbag2 mcap bag (with
metadata.yaml) so that every other tool, including `ros2 bag`, can open it again.
"""
from __future__ import annotations

import argparse
import contextlib
import sqlite3
import struct
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, make_reader
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from starshade_msgs_py.stamps import EPOCH_KEY, NS_PER_S, header_ns, to_sim_ns

# The project only uses standard Jazzy message types; one shared typestore is enough.
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


class BagError(Exception):
    """A bag that cannot be read at all; str(error) is a one-line explanation for the user."""


@dataclass
class RawMessage:
    """One recorded message: topic, ROS type name, bag (log) timestamp in ns, CDR bytes."""
    topic: str
    msgtype: str
    log_ns: int
    data: bytes


@dataclass
class BagReader:
    """An opened bag. Use as a context manager or call `close()`.

    `topics` maps topic name → message type; `counts` maps topic → number of messages when the
    storage knows it up front (rosbag2 metadata; for recovered bags after the first full pass).
    """
    path: Path
    kind: str                                   # 'rosbag2', 'recovered mcap', 'recovered sqlite3'
    topics: dict[str, str]
    counts: dict[str, int] = field(default_factory=dict)
    warning: str | None = None
    _any: Any = None                            # rosbags AnyReader for intact bags
    # per topic, the first offered QoS profile recorded (rosbags Qos); none for recovered bags
    qos: dict[str, Any] = field(default_factory=dict)
    epoch_ns: int = 0                           # ROS time of sim time 0 (see the module docstring)
    _mcap_files: list[Path] = field(default_factory=list)
    _db3_files: list[Path] = field(default_factory=list)

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Close the bag (idempotent)."""
        if self._any is not None:
            self._any.close()
            self._any = None

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Yield the recorded messages of `topics` (all when None). Intact bags come in log-time
        order; recovered ones in file order (consumers that care sort by header stamp)."""
        wanted = None if topics is None else set(topics)
        if self._any is not None:
            conns = [c for c in self._any.connections if wanted is None or c.topic in wanted]
            if not conns:
                return
            n = 0
            it = self._any.messages(connections=conns)
            while True:
                try:
                    conn, t_ns, raw = next(it)
                except StopIteration:
                    return
                except Exception as exc:  # a damaged chunk (checksum, decompression, record)
                    # Keep what was read: the storage cannot be read past a damaged chunk.
                    self.add_warning(f'read stopped after {n} messages: {_one_line(exc)}')
                    return
                n += 1
                yield RawMessage(conn.topic, conn.msgtype, t_ns, raw)
        elif self._mcap_files:
            yield from iter_mcap(self._mcap_files, wanted)
        else:
            yield from _iter_db3(self._db3_files, wanted)

    def check_counts(self, read: dict[str, int]) -> None:
        """Compare messages read per topic with the storage's own counts (metadata / index) and
        warn when short: damage inside a chunk can make the reader skip records silently."""
        if self.kind != 'rosbag2':
            return                      # recovered counts come from the same reading
        short = {t: (self.counts[t], n) for t, n in read.items() if t in self.counts and n < self.counts[t]}
        if short:
            self.add_warning('fewer messages read than the bag lists: '
                             + ', '.join(f'{t} {n} of {c}' for t, (c, n) in sorted(short.items())))

    def add_warning(self, text: str) -> None:
        """Append to `warning` (read problems found while iterating)."""
        if self.warning is None or text not in self.warning:
            self.warning = text if self.warning is None else f'{self.warning}; {text}'

    @staticmethod
    def deserialize(data: bytes, msgtype: str):
        """CDR bytes → rosbags message object (attribute access like the rclpy class)."""
        return TYPESTORE.deserialize_cdr(data, msgtype)


def open_bag(path: str | Path) -> BagReader:
    """Open `path` (bag directory, run directory holding `bag/`, .mcap or .db3 file). Raises
    BagError if nothing is readable."""
    path = Path(path)
    if not path.exists():
        raise BagError(f'{path}: no such bag (file or directory)')
    if path.is_dir() and not (path / 'metadata.yaml').exists() and (path / 'bag').is_dir():
        path = path / 'bag'             # a run directory (RUN_DIR/bag, RUN_DIR/summary.json)
    if path.is_dir():
        # */*.mcap: the open split file of a split bag whose last writer was killed
        mcaps = sorted(path.glob('*.mcap')) + sorted(path.glob('*/*.mcap'))
        db3s = sorted(path.glob('*.db3'))
        if (path / 'metadata.yaml').is_file():
            try:
                return _open_rosbag2(path)
            except Exception as exc:  # rosbags raises several types; all mean "not intact"
                reason = _one_line(exc)
                if not mcaps and not db3s:
                    raise BagError(f'{path}: unreadable rosbag2 bag ({reason})') from None
                return _open_fallback(path, mcaps, db3s, f'rosbag2 reader failed ({reason})')
        if not mcaps and not db3s:
            raise BagError(f'{path}: not a bag (no metadata.yaml, no .mcap or .db3 file)')
        return _open_fallback(path, mcaps, db3s, 'no metadata.yaml')
    if path.suffix == '.mcap':
        return _open_fallback(path, [path], [], 'single mcap file')
    if path.suffix == '.db3':
        return _open_fallback(path, [], [path], 'single sqlite3 file')
    raise BagError(f'{path}: not a bag (expected a directory, .mcap or .db3)')


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f'{type(exc).__name__}: {text[0]}' if text else type(exc).__name__


def _open_rosbag2(path: Path) -> BagReader:
    reader = AnyReader([path], default_typestore=TYPESTORE)
    reader.open()
    topics: dict[str, str] = {}
    counts: dict[str, int] = {}
    qos: dict[str, Any] = {}
    for c in reader.connections:
        topics[c.topic] = c.msgtype
        counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
        profiles = getattr(c.ext, 'offered_qos_profiles', None)
        if profiles:
            qos[c.topic] = profiles[0]
    info = yaml.safe_load((path / 'metadata.yaml').read_text()).get('rosbag2_bagfile_information') or {}
    custom = info.get('custom_data') or {}
    return BagReader(path, 'rosbag2', topics, counts, None, reader, qos=qos,
                     epoch_ns=_epoch(custom) if EPOCH_KEY in custom else _run_epoch(path))


def _open_fallback(path: Path, mcaps: list[Path], db3s: list[Path], why: str) -> BagReader:
    """Recovery: scan the storage files once to learn topics and counts and to find where they
    stop; the warning tells the user what was recovered."""
    stats: dict = {}
    if mcaps:
        kind, scan = 'recovered mcap', iter_mcap(mcaps, None, stats)
    else:
        kind, scan = 'recovered sqlite3', _iter_db3(db3s, None, stats)
    topics: dict[str, str] = {}
    counts: dict[str, int] = {}
    try:
        for m in scan:
            topics[m.topic] = m.msgtype
            counts[m.topic] = counts.get(m.topic, 0) + 1
    except Exception as exc:
        raise BagError(f'{path}: unreadable ({_one_line(exc)})') from None
    total = sum(counts.values())
    if total == 0:
        raise BagError(f'{path}: {why} and no readable message in it '
                       f'({stats.get("stop", "empty storage")})')
    stop = stats.get('stop')
    tail = f'; stopped at {stop}' if stop else ''
    warning = (f'{why}: recovered {total} messages on {len(topics)} topic{"s" if len(topics) > 1 else ""} from '
               f'{", ".join(p.name for p in (mcaps or db3s))}{tail}')
    embedded = _mcap_custom_data(mcaps[0]) if mcaps else {}
    epoch_ns = _epoch(embedded) if EPOCH_KEY in embedded else _run_epoch(path)
    return BagReader(path, kind, topics, counts, warning, epoch_ns=epoch_ns,
                     _mcap_files=list(mcaps), _db3_files=list(db3s))


def _epoch(custom: dict[str, str]) -> int:
    """The epoch recorded in a bag's custom data (a decimal string of ns)."""
    try:
        return int(custom[EPOCH_KEY])
    except ValueError:
        raise BagError(f'custom_data {EPOCH_KEY}: not an integer ({custom[EPOCH_KEY]!r})') from None


def _mcap_custom_data(path: Path) -> dict[str, str]:
    """The custom data of the rosbag2 metadata record of a closed mcap file ({} when it has none:
    a killed writer never wrote it)."""
    try:
        with open(path, 'rb') as stream:
            for record in make_reader(stream).iter_metadata():
                if record.name == 'rosbag2' and 'serialized_metadata' in record.metadata:
                    info = yaml.safe_load(record.metadata['serialized_metadata'])
                    return dict((info or {}).get('custom_data') or {})
    except Exception:  # no summary, footer or metadata index (a truncated file): nothing recorded
        return {}
    return {}


def _run_epoch(bag: Path) -> int:
    """The `epoch_ros_ns` of the run whose directory holds `bag` (its params.yaml), else 0."""
    run_dir = bag.parent.parent if bag.is_file() else bag.parent
    params = run_dir / 'params.yaml'
    if not params.is_file():
        return 0
    try:
        nodes = yaml.safe_load(params.read_text()) or {}
    except (OSError, yaml.YAMLError):
        return 0
    for node in nodes.values():
        value = (node.get('ros__parameters') or {}).get('epoch_ros_ns') if isinstance(node, dict) else None
        if isinstance(value, int):
            return value
    return 0


def iter_mcap(files: list[Path], wanted: set[str] | None, stats: dict | None = None) -> Iterator[RawMessage]:
    """Messages of mcap files read front to back, closed or not.

    Parameters
    ----------
    files : list of Path
        mcap files, read in this order.
    wanted : set of str or None
        Topics to yield (all when None).
    stats : dict, optional
        Receives under 'stop' why a file ended early: a truncated tail (a killed writer) ends
        the file quietly.

    Yields
    ------
    RawMessage
        In file order.
    """
    for f in files:
        with open(f, 'rb') as stream:
            reader = NonSeekingReader(stream, record_size_limit=1 << 31)
            it = reader.iter_messages(topics=sorted(wanted) if wanted is not None else None,
                                      log_time_order=False)
            while True:
                try:
                    schema, channel, message = next(it)
                except StopIteration:
                    break
                except Exception as exc:
                    # A killed writer leaves a partial last record (short read) and no footer;
                    # damage elsewhere shows as any decoding error. Either way: stop here.
                    if stats is not None:
                        what = 'truncated record' if isinstance(exc, (struct.error, EOFError, EndOfFile)) else _one_line(exc)
                        stats['stop'] = f'{f.name} ({f.stat().st_size} bytes): {what}'
                    break
                msgtype = schema.name if schema is not None else ''
                yield RawMessage(channel.topic, msgtype, message.log_time, message.data)


def mcap_channel_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """The metadata of every channel of an mcap file, by topic (rosbag2 keeps the offered QoS
    profiles and the topic type hash there).

    Parameters
    ----------
    path : str or Path
        An mcap file (one storage file of a bag).

    Returns
    -------
    dict
        topic → {metadata key: value}.
    """
    with open(path, 'rb') as stream:
        summary = make_reader(stream).get_summary()
    channels = summary.channels.values() if summary is not None else ()
    return {c.topic: dict(c.metadata) for c in channels}


def _iter_db3(files: list[Path], wanted: set[str] | None, stats: dict | None = None) -> Iterator[RawMessage]:
    """Messages straight from rosbag2's sqlite3 schema (tables `topics`, `messages`)."""
    for f in files:
        try:
            con = sqlite3.connect(f'file:{f}?mode=ro', uri=True)
            try:
                topic_rows = con.execute('SELECT id, name, type FROM topics').fetchall()
                by_id = {i: (n, t) for i, n, t in topic_rows if wanted is None or n in wanted}
                rows = con.execute('SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp')
                for topic_id, t_ns, data in rows:
                    if topic_id in by_id:
                        name, msgtype = by_id[topic_id]
                        yield RawMessage(name, msgtype, t_ns, bytes(data))
            finally:
                con.close()
        except sqlite3.Error as exc:
            if stats is not None:
                stats['stop'] = f'{f.name}: {_one_line(exc)}'


def recover(src: str | Path, dst: str | Path) -> tuple[int, str | None]:
    """Rewrite every readable message of `src` into a new rosbag2 mcap bag at `dst` (a directory
    that must not exist). Returns (messages written, warning of the source or None).
    Messages of types outside the Jazzy typestore are skipped (the project uses none)."""
    dst = Path(dst)
    if dst.exists():
        raise BagError(f'{dst}: already exists; choose a new output directory')
    written = 0
    with open_bag(src) as bag:
        unknown = sorted({t for t in bag.topics.values() if t not in TYPESTORE.types})
        with Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            writer.set_custom_data(EPOCH_KEY, str(bag.epoch_ns))     # the log times stay ROS time
            conns = {topic: writer.add_connection(topic, msgtype, typestore=TYPESTORE)
                     for topic, msgtype in sorted(bag.topics.items()) if msgtype not in unknown}
            # mcap readers want log times non-decreasing per channel for indexed reads: sort.
            msgs = sorted((m for m in bag.messages() if m.topic in conns), key=lambda m: m.log_ns)
            for m in msgs:
                writer.write(conns[m.topic], m.log_ns, m.data)
                written += 1
        warning = bag.warning
    if unknown:
        extra = f'skipped unknown types {", ".join(unknown)}'
        warning = f'{warning}; {extra}' if warning else extra
    return written, warning


def main(argv: list[str] | None = None) -> int:
    """Command line of scripts/recover_bag.py (see its docstring)."""
    ap = argparse.ArgumentParser(prog='recover_bag.py',
                                 description='Rewrite the readable part of a damaged bag into a new rosbag2 mcap bag.')
    ap.add_argument('src', help='damaged bag: directory (mcap/db3 without metadata.yaml) or .mcap/.db3 file')
    ap.add_argument('dst', nargs='?', default=None,
                    help='new bag directory (must not exist); default: SRC_recovered next to SRC')
    args = ap.parse_args(argv)
    src = Path(args.src)
    dst = Path(args.dst) if args.dst else src.with_name(f'{src.stem if src.is_file() else src.name}_recovered')
    try:
        n, warning = recover(src, dst)
    except (BagError, OSError) as exc:
        print(f'recover_bag: error: {exc}', file=sys.stderr)
        return 1
    if warning:
        print(f'recover_bag: warning: {warning}', file=sys.stderr)
    print(f'wrote {n} messages to {dst}')
    return 0



# ----------------------------------------------------------------------------- fast column decoding
# Deserialising 21600 messages per topic with rosbags costs ~0.4 s per topic; analysis needs a
# few numbers from each. Messages of one topic in this project have one fixed layout (constant
# frame ids and array lengths), so their CDR payloads have the same length and the wanted float64
# fields sit at the same offsets: stack the payloads into a 2-D byte array and view the columns.
# Anything that does not fit (other lengths, big-endian data, another layout) returns None and the
# caller falls back to full deserialisation — the fast path is an optimisation, never a guess.

_CDR_LE = b'\x00\x01\x00\x00'     # encapsulation header: plain CDR, little endian


def _align(pos: int, n: int) -> int:
    return (pos + n - 1) // n * n


def _u32(buf: bytes, pos: int) -> int:
    return int.from_bytes(buf[pos:pos + 4], 'little')


def _layout(msgtype: str, body: bytes) -> tuple[dict, list[int]] | None:
    """Offsets (in the CDR body, after the encapsulation header) of the wanted fields of one
    message, and the offsets of the length fields that must be equal in every message."""
    checks = [8]                                   # header.frame_id length
    if msgtype == 'std_msgs/msg/Float64MultiArray':
        pos, checks = 4, [0]                       # layout.dim count
        for _ in range(_u32(body, 0)):
            pos = _align(pos, 4)
            checks.append(pos)
            pos += 4 + _u32(body, pos) + 8         # label, size, stride
            pos = _align(pos, 4)
        pos += 4                                   # data_offset
        pos = _align(pos, 4)
        checks.append(pos)
        n = _u32(body, pos)
        start = _align(pos + 4, 8)
        return ({'data': (start, n)}, checks) if start + 8 * n == len(body) else None
    pos = 12 + _u32(body, 8)                       # after header (stamp, frame_id)
    if msgtype == 'nav_msgs/msg/Odometry':
        pos = _align(pos, 4)
        checks.append(pos)
        pos = _align(pos + 4 + _u32(body, pos), 8)  # after child_frame_id
        twist = pos + 56 + 288
        fields = {'pos': (pos, 3), 'pos_cov': (pos + 56, 36), 'vel': (twist, 3), 'vel_cov': (twist + 48, 36)}
        end = twist + 48 + 288
    elif msgtype == 'geometry_msgs/msg/AccelStamped':
        pos = _align(pos, 8)
        fields, end = {'lin': (pos, 3)}, pos + 48
    elif msgtype == 'geometry_msgs/msg/AccelWithCovarianceStamped':
        pos = _align(pos, 8)
        fields, end = {'lin': (pos, 3), 'cov': (pos + 48, 36)}, pos + 48 + 288
    elif msgtype == 'geometry_msgs/msg/Vector3Stamped':
        pos = _align(pos, 8)
        fields, end = {'vec': (pos, 3)}, pos + 24
    else:
        return None
    return (fields, checks) if end == len(body) else None


def _fast_columns(msgtype: str, payloads: list[bytes], epoch_ns: int) -> dict[str, np.ndarray] | None:
    """`decode_columns` by byte offsets, or None if the fast path does not apply."""
    if not payloads:
        return None
    length = len(payloads[0])
    if length < 16 or any(len(p) != length for p in payloads):
        return None
    rows = np.frombuffer(b''.join(payloads), dtype=np.uint8).reshape(len(payloads), length)
    if not np.all(rows[:, :4] == np.frombuffer(_CDR_LE, dtype=np.uint8)):
        return None
    layout = _layout(msgtype, bytes(payloads[0][4:]))
    if layout is None:
        return None
    fields, checks = layout
    body = rows[:, 4:]
    for c in checks:                              # same strings/array lengths in every message
        if not np.all(body[:, c:c + 4] == body[0, c:c + 4]):
            return None
    out = {}
    if msgtype != 'std_msgs/msg/Float64MultiArray':
        sec = body[:, 0:4].copy().view('<i4')[:, 0].astype(np.int64)
        nsec = body[:, 4:8].copy().view('<u4')[:, 0].astype(np.int64)
        out['stamp_ns'] = sec * NS_PER_S + nsec - np.int64(epoch_ns)
    for name, (off, n) in fields.items():
        out[name] = body[:, off:off + 8 * n].copy().view('<f8').reshape(len(payloads), n)
    return out


def _slow_columns(msgtype: str, payloads: list[bytes], epoch_ns: int) -> tuple[dict[str, np.ndarray], int]:
    """`decode_columns` by full deserialisation (any layout)."""
    msgs: list[Any] = []
    for p in payloads:
        # A damaged payload: rosbags raises whatever the garbage provokes.
        with contextlib.suppress(Exception):
            msgs.append(TYPESTORE.deserialize_cdr(p, msgtype))
    bad = len(payloads) - len(msgs)
    if not msgs:
        return {}, bad

    def xyz(v):
        return (v.x, v.y, v.z)
    cols: dict[str, list] = {}
    if msgtype == 'std_msgs/msg/Float64MultiArray':
        width = max((len(m.data) for m in msgs), default=0)
        data = np.zeros((len(msgs), width))
        for i, m in enumerate(msgs):     # a malformed (short) array still counts as one message
            data[i, :len(m.data)] = m.data
        return {'data': data}, bad
    for m in msgs:
        row = {'stamp_ns': to_sim_ns(header_ns(m.header), epoch_ns)}
        if msgtype == 'nav_msgs/msg/Odometry':
            row.update(pos=xyz(m.pose.pose.position), pos_cov=m.pose.covariance,
                       vel=xyz(m.twist.twist.linear), vel_cov=m.twist.covariance)
        elif msgtype == 'geometry_msgs/msg/AccelStamped':
            row.update(lin=xyz(m.accel.linear))
        elif msgtype == 'geometry_msgs/msg/AccelWithCovarianceStamped':
            row.update(lin=xyz(m.accel.accel.linear), cov=m.accel.covariance)
        elif msgtype == 'geometry_msgs/msg/Vector3Stamped':
            row.update(vec=xyz(m.vector))
        else:
            raise ValueError(f'no column decoding for {msgtype}')
        for k, v in row.items():
            cols.setdefault(k, []).append(v)
    return {k: np.asarray(v, dtype=np.int64 if k == 'stamp_ns' else float) for k, v in cols.items()}, bad


COLUMN_TYPES = ('nav_msgs/msg/Odometry', 'geometry_msgs/msg/AccelStamped',
                'geometry_msgs/msg/AccelWithCovarianceStamped', 'geometry_msgs/msg/Vector3Stamped',
                'std_msgs/msg/Float64MultiArray')


def decode_columns(msgtype: str, payloads: list[bytes], *, epoch_ns: int,
                   fast: bool = True) -> tuple[dict[str, np.ndarray], int]:
    """The fields analysis needs of many messages of one of COLUMN_TYPES, as arrays:
    'stamp_ns' (N,) int64 sim time (the stamps less `epoch_ns`, `BagReader.epoch_ns`) for stamped types; Odometry 'pos', 'vel' (N, 3), 'pos_cov', 'vel_cov'
    (N, 36); AccelStamped 'lin'; AccelWithCovarianceStamped 'lin', 'cov'; Vector3Stamped 'vec';
    Float64MultiArray 'data' (N, width). Byte offsets when every payload has the same layout,
    full deserialisation otherwise (same result). Also returns the number of payloads that
    could not be decoded (damaged storage) and were left out."""
    if fast:
        cols = _fast_columns(msgtype, payloads, epoch_ns)
        if cols is not None:
            return cols, 0
    return _slow_columns(msgtype, payloads, epoch_ns)


if __name__ == "__main__":     # python -m starshade_sim.bag.reader (the docker image has no scripts/ venv)
    sys.exit(main())
