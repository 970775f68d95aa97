"""Reading damaged bags: truncated mcap (killed writer), missing metadata.yaml, garbage; recover."""
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import synthbag

from starshade_sim.bag.reader import BagError, open_bag, recover

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    d = tmp_path_factory.mktemp('bagio')
    return synthbag.write_bag(synthbag.simulate(2000), d / 'bag')


def _total(reader):
    return sum(1 for _ in reader.messages())


def test_intact_bag(bag):
    with open_bag(bag) as b:
        assert b.kind == 'rosbag2' and b.warning is None
        assert b.topics == synthbag.TOPIC_TYPES
        assert _total(b) == sum(b.counts.values())


def test_missing_metadata_recovers_everything(bag, tmp_path):
    d = tmp_path / 'nometa'
    d.mkdir()
    shutil.copy(next(bag.glob('*.mcap')), d)
    with open_bag(bag) as ref:
        want = dict(ref.counts)
    with open_bag(d) as b:
        assert b.kind == 'recovered mcap'
        assert 'no metadata.yaml' in b.warning
        assert b.counts == want
        assert b.topics == synthbag.TOPIC_TYPES
        for m in b.messages(['/gnc/estimate']):
            assert b.deserialize(m.data, m.msgtype).header.frame_id == 'formation'


def test_truncated_mcap_recovers_a_prefix(bag, tmp_path):
    data = next(bag.glob('*.mcap')).read_bytes()
    d = tmp_path / 'killed'
    d.mkdir()
    (d / 'bag.mcap').write_bytes(data[: int(len(data) * 0.6)])   # cut mid-chunk, no footer
    with open_bag(bag) as ref:
        total = sum(ref.counts.values())
    with open_bag(d) as b:
        got = _total(b)
        assert 0 < got < total
        assert 'truncated' in b.warning
        # Every recovered message deserialises: cuts happen only between whole records.
        for m in b.messages():
            b.deserialize(m.data, m.msgtype)
    out = tmp_path / 'recovered'
    n, warning = recover(d, out)
    assert n == got and 'truncated' in warning
    with open_bag(out) as b:
        assert b.kind == 'rosbag2' and b.warning is None
        assert sum(b.counts.values()) == got


def test_sqlite_without_metadata(tmp_path):
    bag = synthbag.write_bag(synthbag.simulate(300), tmp_path / 'bag', storage='sqlite3')
    (bag / 'metadata.yaml').unlink()
    with open_bag(bag) as b:
        assert b.kind == 'recovered sqlite3'
        assert b.counts['/truth/relative'] == 300


def test_unreadable_inputs_raise_one_line(tmp_path):
    (tmp_path / 'garbage.mcap').write_bytes(b'not an mcap file at all' * 10)
    (tmp_path / 'empty').mkdir()
    for p in (tmp_path / 'garbage.mcap', tmp_path / 'empty', tmp_path / 'missing'):
        with pytest.raises(BagError) as e:
            open_bag(p)
        assert '\n' not in str(e.value)


def test_cli_on_damaged_bags(bag, tmp_path):
    data = next(bag.glob('*.mcap')).read_bytes()
    d = tmp_path / 'killed'
    d.mkdir()
    (d / 'bag.mcap').write_bytes(data[: len(data) // 2])
    script = str(ROOT / 'scripts' / 'analyze_bag.py')
    res = subprocess.run([sys.executable, script, str(d), '--out', str(tmp_path / 'o'), '--no-plots'],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert 'warning' in res.stderr and 'Traceback' not in res.stderr
    (tmp_path / 'garbage.mcap').write_bytes(b'\x00' * 1000)
    res = subprocess.run([sys.executable, script, str(tmp_path / 'garbage.mcap'), '--out', str(tmp_path / 'o2')],
                         capture_output=True, text=True)
    assert res.returncode == 1 and 'Traceback' not in res.stderr
    assert res.stderr.startswith('analyze_bag: error:')
    rec = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'recover_bag.py'), str(d), str(tmp_path / 'fixed')],
                         capture_output=True, text=True)
    assert rec.returncode == 0, rec.stderr
    assert (tmp_path / 'fixed' / 'metadata.yaml').is_file()


def test_other_front_ends_on_unreadable_bags(tmp_path):
    (tmp_path / 'garbage.mcap').write_bytes(b'\x00' * 100)
    for script in ('rerun_gnc.py', 'recover_bag.py'):
        args = [str(tmp_path / 'garbage.mcap')] + ([str(tmp_path / 'out')] if script == 'recover_bag.py' else [])
        res = subprocess.run([sys.executable, str(ROOT / 'scripts' / script), *args], capture_output=True, text=True)
        assert res.returncode == 1 and 'Traceback' not in res.stderr, (script, res.stderr)
        assert len(res.stderr.strip().splitlines()) == 1


WRITER = '''
import sys, time
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
ts = get_typestore(Stores.ROS2_JAZZY)
Clock, Time = ts.types['rosgraph_msgs/msg/Clock'], ts.types['builtin_interfaces/msg/Time']
w = Writer(sys.argv[1], version=9, storage_plugin=StoragePlugin.MCAP)
w.open()
c = w.add_connection('/clock', 'rosgraph_msgs/msg/Clock', typestore=ts)
for k in range(int(sys.argv[2])):
    w.write(c, k * 10**9, ts.serialize_cdr(Clock(clock=Time(sec=k, nanosec=0)), 'rosgraph_msgs/msg/Clock'))
print('written', flush=True)
time.sleep(120)
'''


def test_sigkilled_writer_is_recovered_but_the_last_chunk(tmp_path):
    """The recorder's situation after kill -9: rosbags' mcap writer never wrote its summary,
    footer or metadata.yaml. recover_bag.py gets back everything but the buffered last chunk."""
    n = 60000
    bag = tmp_path / 'bag'
    proc = subprocess.Popen([sys.executable, '-c', WRITER, str(bag), str(n)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == 'written'
    finally:
        proc.kill()
        proc.wait()
    assert not (bag / 'metadata.yaml').exists()
    res = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'recover_bag.py'), str(bag), str(tmp_path / 'fixed')],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    with open_bag(tmp_path / 'fixed') as b:
        got = [b.deserialize(m.data, m.msgtype).clock.sec for m in b.messages()]
    assert 0.5 * n < len(got) < n
    assert got == list(range(len(got)))        # a gap-free prefix: only the tail is lost


def test_fast_column_decoding_equals_full_deserialisation(bag):
    from starshade_sim.bag.reader import COLUMN_TYPES, decode_columns
    with open_bag(bag) as b:
        by_topic = {}
        for m in b.messages():
            if m.msgtype in COLUMN_TYPES:
                by_topic.setdefault((m.topic, m.msgtype), []).append(m.data)
    assert len(by_topic) == 7
    for (topic, msgtype), payloads in by_topic.items():
        fast, bad_fast = decode_columns(msgtype, payloads, epoch_ns=b.epoch_ns)
        slow, bad_slow = decode_columns(msgtype, payloads, epoch_ns=b.epoch_ns, fast=False)
        assert bad_fast == bad_slow == 0
        assert fast.keys() == slow.keys(), topic
        for k in fast:
            np.testing.assert_array_equal(fast[k], slow[k], err_msg=f'{topic} {k}')


def test_mixed_layouts_fall_back_to_deserialisation():
    # Two frame ids of different lengths on one topic (a rogue publisher): no fixed layout.
    from starshade_sim.bag.reader import decode_columns
    msgs = [synthbag._odom(k * 10**9, 'formation' if k % 2 else 'x', (k, 0, 0), (0, 0, k)) for k in range(4)]
    payloads = [synthbag.TS.serialize_cdr(m, 'nav_msgs/msg/Odometry') for m in msgs]
    cols, bad = decode_columns("nav_msgs/msg/Odometry", payloads, epoch_ns=0)
    assert bad == 0
    np.testing.assert_array_equal(cols['pos'][:, 0], [0, 1, 2, 3])
    np.testing.assert_array_equal(cols['stamp_ns'], [0, 10**9, 2 * 10**9, 3 * 10**9])


def test_damaged_chunk_keeps_what_is_readable(bag, tmp_path):
    """Random bytes over the middle of an intact bag (bit rot, a bad copy): the analysis keeps
    what can be read, says so, and marks its verdicts as covering only that part."""
    import random

    from starshade_sim.bag import analysis
    d = tmp_path / 'damaged'
    shutil.copytree(bag, d)
    f = next(d.glob('*.mcap'))
    data = bytearray(f.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 100000] = random.Random(3).randbytes(100000)
    f.write_bytes(bytes(data))
    rep = analysis.run(d, tmp_path / 'out', distance_m=synthbag.DISTANCE_M, plots=False)
    assert 0 < rep['bag']['ticks'] < 2000
    assert rep['verdicts']['data_complete'] is False
    assert rep['bag']['warning'] and 'fewer messages read' in rep['bag']['warning']
    res = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'rerun_gnc.py'), str(d)],
                         capture_output=True, text=True)
    assert res.returncode == 0 and 'Traceback' not in res.stderr and 'warning' in res.stderr
