"""A bag whose writer was killed continues in split files (rosbag2's layout), reads as one bag,
and a split bag whose last writer died is still recovered by recover()."""
import shutil

import pytest
import synthbag
import yaml

from starshade_sim.bag.reader import open_bag, recover
from starshade_sim.bag.writer import BagWriter, continue_bag, sealed_splits, split_staging

TICKS = 1200        # ~5 MiB of messages: several 1 MiB chunks per file
EPOCH_NS = 1_798_761_530_816_082_647    # the default scenario's epoch: stamps and log times are ROS time


@pytest.fixture(scope='module')
def stream():
    """(topic, log_ns, cdr) of a synthetic run, as the recorder receives them."""
    run = synthbag.simulate(TICKS)
    run.epoch_ns = EPOCH_NS
    return [(topic, t, synthbag.TS.serialize_cdr(msg, synthbag.TOPIC_TYPES[topic]))
            for topic, t, msg in synthbag.messages(run)]


def _kill(writer: BagWriter, dead_copy_of) -> None:
    """What SIGKILL leaves: the storage file as it is on disk now (the writer's pending chunk is
    in its memory only); the writer object is dropped unclosed."""
    on_disk = dead_copy_of.read_bytes()
    writer._writer.storage.bio.close()
    dead_copy_of.write_bytes(on_disk)


def _write(writer: BagWriter, messages) -> None:
    for topic, t, raw in messages:
        writer.write(topic, t, raw)


def test_killed_writer_continues_in_split_files_that_read_as_one_bag(stream, tmp_path):
    bag = tmp_path / 'bag'
    third = len(stream) // 3
    first = BagWriter(bag, epoch_ns=EPOCH_NS)
    _write(first, stream[:third])
    _kill(first, bag / 'bag.mcap')
    assert continue_bag(bag, EPOCH_NS) == 1
    second = BagWriter(bag, epoch_ns=EPOCH_NS, split_index=1)
    _write(second, stream[third:2 * third])
    _kill(second, split_staging(bag, 1) / 'bag_1.mcap')
    assert continue_bag(bag, EPOCH_NS) == 2
    with BagWriter(bag, epoch_ns=EPOCH_NS, split_index=2) as last:
        _write(last, stream[2 * third:])

    # rosbag2's split layout: <bag>_<n>.mcap, every file listed with its own time span and count
    assert [f.name for f in sealed_splits(bag)] == ['bag_0.mcap', 'bag_1.mcap', 'bag_2.mcap']
    assert sorted(p.name for p in bag.iterdir()) == ['bag_0.mcap', 'bag_1.mcap', 'bag_2.mcap', 'metadata.yaml']
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['relative_file_paths'] == ['bag_0.mcap', 'bag_1.mcap', 'bag_2.mcap']
    assert [f['path'] for f in info['files']] == info['relative_file_paths']
    with open_bag(bag) as b:
        assert b.kind == 'rosbag2' and b.warning is None and b.epoch_ns == EPOCH_NS
        read = list(b.messages())
    # what a kill loses is each dead writer's last, unflushed chunk (< 1 MiB uncompressed)
    lost = len(stream) - len(read)
    assert lost > 0 and sum(len(raw) for _, _, raw in stream) - sum(len(m.data) for m in read) < 2 * 2**20
    assert info['message_count'] == len(read) == sum(f['message_count'] for f in info['files'])
    assert {t['topic_metadata']['name']: t['message_count'] for t in info['topics_with_message_count']} \
        == {topic: sum(1 for m in read if m.topic == topic) for topic in b.topics}
    # every file's span and the bag's span are those of its messages (log times)
    times = [m.log_ns for m in read]
    assert times == sorted(times)
    assert info['starting_time']['nanoseconds_since_epoch'] == times[0]
    assert info['duration']['nanoseconds'] == times[-1] - times[0]
    end = 0
    for f in info['files']:
        start = f['starting_time']['nanoseconds_since_epoch']
        assert start >= end and f['message_count'] > 0
        end = start + f['duration']['nanoseconds']
    # the messages read are the stream's, in order, with a hole where each writer died
    expected = iter(stream)
    for m in read:
        assert any((m.topic, m.log_ns, m.data) == s for s in expected)
    # the QoS and type hash of every topic survive the split (they were read from the files)
    assert {t['topic_metadata']['name'] for t in info['topics_with_message_count']
            if t['topic_metadata']['offered_qos_profiles']} == set(b.topics)


def test_a_split_bag_whose_last_writer_died_is_recovered(stream, tmp_path):
    bag = tmp_path / 'bag'
    half = len(stream) // 2
    first = BagWriter(bag, epoch_ns=EPOCH_NS)
    _write(first, stream[:half])
    _kill(first, bag / 'bag.mcap')
    continue_bag(bag, EPOCH_NS)
    second = BagWriter(bag, epoch_ns=EPOCH_NS, split_index=1)
    _write(second, stream[half:])
    _kill(second, split_staging(bag, 1) / 'bag_1.mcap')
    with open_bag(bag) as b:
        assert b.kind == 'recovered mcap' and 'no metadata.yaml' in b.warning
        recovered = sum(b.counts.values())
    with open_bag(bag / 'bag_0.mcap') as sealed:
        in_first = sum(sealed.counts.values())
    assert in_first < recovered < len(stream)         # both files contribute
    n, _ = recover(bag, tmp_path / 'fixed')
    assert n == recovered
    with open_bag(tmp_path / 'fixed') as b:
        assert b.kind == 'rosbag2' and sum(b.counts.values()) == recovered


def test_continuing_a_bag_that_was_never_opened_starts_a_plain_one(tmp_path):
    assert continue_bag(tmp_path / 'bag', EPOCH_NS) == 0
    (tmp_path / 'bag').mkdir()
    assert continue_bag(tmp_path / 'bag', EPOCH_NS) == 0 and not (tmp_path / 'bag').exists()


def test_a_writer_killed_before_its_first_chunk_leaves_an_empty_split_file(stream, tmp_path):
    bag = tmp_path / 'bag'
    first = BagWriter(bag, epoch_ns=EPOCH_NS)
    _write(first, stream[:50])
    _kill(first, bag / 'bag.mcap')
    assert continue_bag(bag, EPOCH_NS) == 1
    with BagWriter(bag, epoch_ns=EPOCH_NS, split_index=1) as second:
        _write(second, stream[50:100])
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert [f['message_count'] for f in info['files']] == [0, 50]
    assert info['starting_time']['nanoseconds_since_epoch'] == stream[50][1]
    with open_bag(bag) as b:
        assert sum(1 for _ in b.messages()) == 50
    shutil.rmtree(bag)
