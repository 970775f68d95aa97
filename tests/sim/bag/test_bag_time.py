"""Time in a bag: stamps and log times are ROS time on the scenario's UTC date (the epoch plus sim
time), the bag records its epoch in rosbag2's custom_data, and the bag tools read everything back
in sim time — from an intact bag, a bare mcap file, a killed recorder's bag beside its run's
params.yaml, and a bag from before the epoch was recorded (stamps in sim time)."""
import json
import shutil
from datetime import UTC, datetime

import pytest
import synthbag
import yaml

from starshade_msgs_py.epoch import tdb_jd_to_utc
from starshade_msgs_py.stamps import EPOCH_KEY, NS_PER_S, header_ns, time_ns
from starshade_sim.bag import analysis
from starshade_sim.bag.reader import open_bag
from starshade_sim.run.inprocess import run_inprocess
from starshade_sim.run.scenario import load_scenario, write_params_file
from starshade_sim.run.setup import prepare_run

TICKS = 4
DEFAULT_EPOCH_TDB_JD = 2461406.5      # 2027-01-01 00:00 TDB, the default scenario's epoch


@pytest.fixture(scope='module')
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp('run')
    setup = prepare_run(load_scenario(), seed=2, duration_s=TICKS)
    write_params_file(out / 'params.yaml', setup.node_params)
    run_inprocess(setup, out / 'bag')
    return out


def test_stamps_and_log_times_are_the_epoch_plus_sim_time(run_dir):
    iso, epoch_ns = tdb_jd_to_utc(DEFAULT_EPOCH_TDB_JD)
    info = yaml.safe_load((run_dir / 'bag' / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['custom_data'] == {EPOCH_KEY: str(epoch_ns)}
    assert info['starting_time']['nanoseconds_since_epoch'] == epoch_ns
    with open_bag(run_dir / 'bag') as bag:
        assert bag.epoch_ns == epoch_ns
        msgs = list(bag.messages())
        clocks = [time_ns(bag.deserialize(m.data, m.msgtype).clock) for m in msgs if m.topic == '/clock']
        assert clocks == [epoch_ns + k * NS_PER_S for k in range(TICKS)]
        for m in msgs:
            assert m.log_ns in clocks, m.topic
            msg = bag.deserialize(m.data, m.msgtype)
            if hasattr(msg, 'header'):
                # every header is its tick's /clock (shear and range tags are the sensors' own)
                stamp = header_ns(msg.header)
                assert stamp == m.log_ns or m.topic in ('/sensors/shear', '/sensors/range'), m.topic
                assert abs(stamp - m.log_ns) < 2 * NS_PER_S, m.topic
    first = datetime.fromtimestamp(clocks[0] / NS_PER_S, UTC)
    assert first.isoformat(timespec='milliseconds').replace('+00:00', 'Z') == iso == '2026-12-31T23:58:50.816Z'


def test_every_reading_path_finds_the_epoch(run_dir, tmp_path):
    epoch_ns = tdb_jd_to_utc(DEFAULT_EPOCH_TDB_JD)[1]
    (mcap,) = (run_dir / 'bag').glob('*.mcap')
    with open_bag(mcap) as bag:                 # a bare mcap file: its embedded rosbag2 metadata
        assert bag.kind == 'recovered mcap' and bag.epoch_ns == epoch_ns
    # a killed recorder: no metadata.yaml and an mcap cut short (no footer, no metadata record)
    killed = tmp_path / 'killed'
    (killed / 'bag').mkdir(parents=True)
    data = mcap.read_bytes()
    (killed / 'bag' / mcap.name).write_bytes(data[:len(data) * 3 // 4])
    with open_bag(killed / 'bag') as bag:
        assert bag.epoch_ns == 0                # nothing says which epoch
    shutil.copy(run_dir / 'params.yaml', killed / 'params.yaml')
    with open_bag(killed / 'bag') as bag:       # the run directory's params.yaml does
        assert bag.epoch_ns == epoch_ns


def test_analysis_is_in_sim_time_whatever_the_epoch(tmp_path):
    """One synthetic run written twice, stamps from 0 (a bag from before the epoch was recorded)
    and on the default epoch's date: the same report, to the number."""
    run = synthbag.simulate(900)
    plain = synthbag.write_bag(run, tmp_path / 'plain' / 'bag')
    run.epoch_ns = tdb_jd_to_utc(DEFAULT_EPOCH_TDB_JD)[1]
    dated = synthbag.write_bag(run, tmp_path / 'dated' / 'bag')
    reports = []
    for bag in (plain, dated):
        report = analysis.run(bag, bag.parent / 'analysis', plots=False)
        reports.append(json.loads(json.dumps(report).replace(str(bag.parent), 'RUN_DIR')))
    assert reports[0] == reports[1]
    assert [b['t_s'] for b in reports[1]['burns']] == [float(b.k) for b in run.burns] != []
