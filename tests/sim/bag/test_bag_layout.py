"""Bags as rosbag2 Jazzy writes them (metadata version 9): each topic with the offered QoS profile
of its publisher and its RIHS01 type hash, in metadata.yaml and in each mcap channel's metadata;
`ros_distro: jazzy` in metadata.yaml and inside the storage; replay republishes with the
recorded profile."""
import contextlib
import sqlite3

import numpy as np
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.storage_mcap import McapWriter

from starshade_msgs_py.topics import ALL_TOPICS, QOS_DEPTH
from starshade_sim.bag import writer as bag_writer
from starshade_sim.bag.reader import mcap_channel_metadata, open_bag
from starshade_sim.run.inprocess import run_inprocess
from starshade_sim.run.scenario import load_scenario
from starshade_sim.run.setup import prepare_run

GRAPH_PROFILE = {'history': 'keep_last', 'depth': QOS_DEPTH, 'reliability': 'reliable', 'durability': 'volatile',
                 'liveliness': 'automatic'}


def _bag(tmp_path, storage):
    run_inprocess(prepare_run(load_scenario(), seed=2, duration_s=5), tmp_path / storage, storage)
    return tmp_path / storage


def test_mcap_bag_layout_is_rosbag2_jazzys(tmp_path):
    bag = _bag(tmp_path, 'mcap')
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['ros_distro'] == 'jazzy'
    topics = {t['topic_metadata']['name']: t['topic_metadata'] for t in info['topics_with_message_count']}
    assert set(topics) == {t.name for t in ALL_TOPICS}
    channels = mcap_channel_metadata(bag / 'mcap.mcap')
    for name, meta in topics.items():
        (profile,) = meta['offered_qos_profiles']
        assert {k: profile[k] for k in GRAPH_PROFILE} == GRAPH_PROFILE, name
        assert meta['type_description_hash'].startswith('RIHS01_') and len(meta['type_description_hash']) == 71
        assert set(channels[name]) == {'offered_qos_profiles', 'topic_type_hash'}
        assert channels[name]['topic_type_hash'] == meta['type_description_hash']
        assert yaml.safe_load(channels[name]['offered_qos_profiles']) == [profile]
    assert b'ros_distro: jazzy' in (bag / 'mcap.mcap').read_bytes()


def test_sqlite3_bag_records_distro_and_profiles(tmp_path):
    bag = _bag(tmp_path, 'sqlite3')
    (db3,) = bag.glob('*.db3')
    with contextlib.closing(sqlite3.connect(db3)) as db:
        assert db.execute('SELECT ros_distro FROM schema').fetchone() == ('jazzy',)
        profiles = [yaml.safe_load(q) for (q,) in db.execute('SELECT offered_qos_profiles FROM topics')]
    assert len(profiles) == len(ALL_TOPICS)
    assert all(p[0]['reliability'] == 'reliable' and p[0]['depth'] == QOS_DEPTH for p in profiles)


def test_replay_uses_the_recorded_profile(tmp_path):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

    from starshade_sim.live.replay import recorded_qos
    with open_bag(_bag(tmp_path, 'mcap')) as bag:
        qos = recorded_qos(bag.qos['/truth/relative'])
    assert (qos.history, qos.depth, qos.reliability, qos.durability) == (
        HistoryPolicy.KEEP_LAST, QOS_DEPTH, ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)


def test_fast_mcap_writing_writes_rosbags_bytes(tmp_path, monkeypatch):
    """BagWriter's own message and chunk framing write the very bytes rosbags' writer writes
    (compared with rosbags' methods put back): several chunks, every topic, log times out of
    order and repeated, empty and odd-sized payloads."""
    rng = np.random.default_rng(5)
    topics = [t.name for t in ALL_TOPICS]
    messages = [(topics[int(rng.integers(len(topics)))], int(rng.integers(0, 10**12)),
                 rng.bytes(int(rng.integers(0, 900)))) for _ in range(6000)]

    def write(path):
        with bag_writer.BagWriter(path, epoch_ns=0) as w:
            for topic, t_ns, raw in messages:
                w.write(topic, t_ns, raw)
        return path

    ours = write(tmp_path / 'ours' / 'bag')
    monkeypatch.setattr(bag_writer._JazzyMcapWriter, 'write', McapWriter.write)
    monkeypatch.setattr(bag_writer._JazzyMcapWriter, 'close_chunk', McapWriter.close_chunk)
    monkeypatch.setattr(bag_writer._JazzyWriter, 'write', Writer.write)
    theirs = write(tmp_path / 'theirs' / 'bag')
    with open(ours / 'bag.mcap', 'rb') as f:
        assert len(make_reader(f).get_summary().chunk_indexes) >= 3
    assert (ours / 'bag.mcap').read_bytes() == (theirs / 'bag.mcap').read_bytes()
    assert (ours / 'metadata.yaml').read_text() == (theirs / 'metadata.yaml').read_text()
