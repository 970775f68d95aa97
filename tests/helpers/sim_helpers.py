"""Reading the truth trajectory and per-topic counts back from a bag (independent of the code
under test: plain rosbags deserialisation and the bag's own metadata.yaml), times in sim time:
the bag's stamps less the epoch it records."""
from pathlib import Path

import numpy as np
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from starshade_msgs_py.diagnostics import HEARTBEAT_KEY


def _default_epoch_ns() -> int:
    # /clock and every stamp on the wire are ROS time: the scenario epoch's UTC instant plus sim
    # time; every live run of the tests flies the default scenario's epoch.
    from starshade_env.config import PARAMS
    from starshade_msgs_py.epoch import tdb_jd_to_utc
    return tdb_jd_to_utc(next(s.default for s in PARAMS if s.name == 'epoch_tdb_jd'))[1]


DEFAULT_EPOCH_NS = _default_epoch_ns()


def bag_epoch_ns(bag: Path) -> int:
    """The ROS time of the run's sim time 0 as its bag records it (metadata.yaml custom_data; 0
    for a bag without it)."""
    info = yaml.safe_load((Path(bag) / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    return int((info.get('custom_data') or {}).get('starshade.epoch_ros_ns', 0))


def read_bag(bag: Path):
    """Per-topic counts and the truth as rows (sim time ns, x, y, z), sorted."""
    epoch = bag_epoch_ns(bag)
    counts, truth = {}, []
    with AnyReader([Path(bag)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for c, _, raw in reader.messages():
            counts[c.topic] = counts.get(c.topic, 0) + 1
            if c.topic == '/truth/relative':
                m = reader.deserialize(raw, c.msgtype)
                p = m.pose.pose.position
                truth.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec - epoch, p.x, p.y, p.z))
    truth = np.array(sorted(truth))
    return counts, truth


def read_payloads(bag: Path, topics: list[str]) -> dict[str, list[bytes]]:
    """The serialized bytes of every message of `topics`, per topic in bag order."""
    out: dict[str, list[bytes]] = {t: [] for t in topics}
    with AnyReader([Path(bag)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for c, _, raw in reader.messages(connections=[c for c in reader.connections if c.topic in out]):
            out[c.topic].append(bytes(raw))
    return out


def read_diagnostics(bag: Path):
    """(sim time ns, name, message, values) of every event status on /diagnostics (heartbeats
    left out: they follow the wall clock), sorted."""
    epoch = bag_epoch_ns(bag)
    out = []
    with AnyReader([Path(bag)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic == '/diagnostics']
        for c, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, c.msgtype)
            t = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec - epoch
            out += [(t, s.name, s.message, tuple((kv.key, kv.value) for kv in s.values)) for s in m.status
                    if not any(kv.key == HEARTBEAT_KEY for kv in s.values)]
    return sorted(out)


def read_stamps(bag: Path):
    """The /clock values and the header stamps of every other stamped topic, as recorded (ROS
    time, ns): ([clock, ...] in bag order, {topic: [stamp, ...]})."""
    clock, stamps = [], {}
    with AnyReader([Path(bag)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for c, _, raw in reader.messages():
            m = reader.deserialize(raw, c.msgtype)
            if c.topic == '/clock':
                clock.append(m.clock.sec * 10**9 + m.clock.nanosec)
            elif hasattr(m, 'header'):
                stamps.setdefault(c.topic, []).append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)
    return clock, stamps
