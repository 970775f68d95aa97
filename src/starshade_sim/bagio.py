"""Read any bag the project writes, including the remains of a killed recorder.

Supported inputs (all without a ROS install, with rosbags and the `mcap` package):
- a rosbag2 directory (metadata.yaml + mcap or sqlite3 storage) — read with rosbags' AnyReader;
- a rosbag2 directory without metadata.yaml, or a single `.mcap` file whose writer was killed
  (no summary section, no footer) — the `mcap` package's NonSeekingReader reads the records
  front to back and stops at the first incomplete one, so everything but the last buffered chunk
  is recovered; the CDR payloads are then deserialised with the rosbags Jazzy typestore;
- a `.db3` file or an sqlite3 bag directory without metadata.yaml — read straight from its
  `topics`/`messages` tables.

Whenever a fallback was used the reader carries a one-line `warning`. Anything unreadable
raises `BagError` with a one-line message: front ends print it and exit 1, never a traceback.

`recover(src, dst)` rewrites whatever is readable into a proper rosbag2 mcap bag (with
metadata.yaml) so that every other tool, including `ros2 bag`, can open it again.
"""
from __future__ import annotations

import sqlite3
import sys
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

from rosbags.typesys import Stores, get_typestore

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
    _any: object | None = None                  # rosbags AnyReader for intact bags
    _mcap_files: list[Path] = field(default_factory=list)
    _db3_files: list[Path] = field(default_factory=list)

    def __enter__(self) -> 'BagReader':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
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
            for conn, t_ns, raw in self._any.messages(connections=conns):
                yield RawMessage(conn.topic, conn.msgtype, t_ns, raw)
        elif self._mcap_files:
            yield from _iter_mcap(self._mcap_files, wanted)
        else:
            yield from _iter_db3(self._db3_files, wanted)

    @staticmethod
    def deserialize(data: bytes, msgtype: str):
        """CDR bytes → rosbags message object (attribute access like the rclpy class)."""
        return TYPESTORE.deserialize_cdr(data, msgtype)


def open_bag(path: str | Path) -> BagReader:
    """Open `path` (bag directory, .mcap or .db3 file). Raises BagError if nothing is readable."""
    path = Path(path)
    if not path.exists():
        raise BagError(f'{path}: no such bag (file or directory)')
    if path.is_dir():
        mcaps = sorted(path.glob('*.mcap'))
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
    from rosbags.highlevel import AnyReader
    reader = AnyReader([path], default_typestore=TYPESTORE)
    reader.open()
    topics, counts = {}, {}
    for c in reader.connections:
        topics[c.topic] = c.msgtype
        counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
    return BagReader(path, 'rosbag2', topics, counts, None, reader)


def _open_fallback(path: Path, mcaps: list[Path], db3s: list[Path], why: str) -> BagReader:
    """Recovery: scan the storage files once to learn topics and counts and to find where they
    stop; the warning tells the user what was recovered."""
    stats: dict = {}
    if mcaps:
        kind, scan = 'recovered mcap', _iter_mcap(mcaps, None, stats)
    else:
        kind, scan = 'recovered sqlite3', _iter_db3(db3s, None, stats)
    topics, counts = {}, {}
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
    warning = (f'{why}: recovered {total} messages on {len(topics)} topics from '
               f'{", ".join(p.name for p in (mcaps or db3s))}{tail}')
    return BagReader(path, kind, topics, counts, warning,
                     _mcap_files=list(mcaps), _db3_files=list(db3s))


def _iter_mcap(files: list[Path], wanted: set[str] | None, stats: dict | None = None) -> Iterator[RawMessage]:
    """Messages of mcap files read front to back; a truncated tail ends the file quietly (the
    reason goes into stats['stop'])."""
    from mcap.exceptions import EndOfFile, McapError
    from mcap.reader import NonSeekingReader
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
                except (struct.error, EOFError, McapError) as exc:
                    # A killed writer leaves a partial last record (short read) and no footer.
                    if stats is not None:
                        what = 'truncated record' if isinstance(exc, (struct.error, EOFError, EndOfFile)) else _one_line(exc)
                        stats['stop'] = f'{f.name}: {what} after {f.stat().st_size} bytes'
                    break
                msgtype = schema.name if schema is not None else ''
                yield RawMessage(channel.topic, msgtype, message.log_time, message.data)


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
    from rosbags.rosbag2 import StoragePlugin, Writer
    dst = Path(dst)
    if dst.exists():
        raise BagError(f'{dst}: already exists; choose a new output directory')
    written = 0
    with open_bag(src) as bag:
        unknown = sorted({t for t in bag.topics.values() if t not in TYPESTORE.types})
        with Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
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
    import argparse
    ap = argparse.ArgumentParser(prog='recover_bag.py',
                                 description='Rewrite the readable part of a damaged bag into a new rosbag2 mcap bag.')
    ap.add_argument('src', help='damaged bag: directory (mcap/db3 without metadata.yaml) or .mcap/.db3 file')
    ap.add_argument('dst', help='new bag directory (must not exist)')
    args = ap.parse_args(argv)
    try:
        n, warning = recover(args.src, args.dst)
    except (BagError, OSError) as exc:
        print(f'recover_bag: error: {exc}', file=sys.stderr)
        return 1
    if warning:
        print(f'recover_bag: warning: {warning}', file=sys.stderr)
    print(f'wrote {n} messages to {args.dst}')
    return 0


if __name__ == "__main__":     # python -m starshade_sim.bagio (the docker image has no scripts/ venv)
    sys.exit(main())
