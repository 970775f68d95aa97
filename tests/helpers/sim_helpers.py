"""Reading the truth trajectory and per-topic counts back from a bag (independent of the code
under test: plain rosbags deserialisation)."""
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from starshade_msgs_py.diagnostics import HEARTBEAT_KEY


def read_bag(bag: Path):
    counts, truth = {}, []
    with AnyReader([Path(bag)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for c, _, raw in reader.messages():
            counts[c.topic] = counts.get(c.topic, 0) + 1
            if c.topic == '/truth/relative':
                m = reader.deserialize(raw, c.msgtype)
                p = m.pose.pose.position
                truth.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, p.x, p.y, p.z))
    truth = np.array(sorted(truth))
    return counts, truth


def read_diagnostics(bag: Path):
    """(stamp ns, name, message, values) of every event status on /diagnostics (heartbeats left
    out: they follow the wall clock), sorted."""
    out = []
    with AnyReader([Path(bag)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic == '/diagnostics']
        for c, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, c.msgtype)
            t = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
            out += [(t, s.name, s.message, tuple((kv.key, kv.value) for kv in s.values)) for s in m.status
                    if not any(kv.key == HEARTBEAT_KEY for kv in s.values)]
    return sorted(out)
