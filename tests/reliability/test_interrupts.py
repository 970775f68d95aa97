"""SIGINT / SIGTERM of the orchestrator at a random moment, and SIGKILL of the recorder: no orphan
node process, a closed readable bag (after SIGKILL of the recorder, continued by its restarted
successor in a split file, with the ticks no file holds listed in the summary)."""
import os
import random
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml
from reliability_helpers import (
    Bag,
    ClockProbe,
    finish,
    next_domain,
    run_pids,
    start_run,
    summary,
    wait_pid,
)

from starshade_sim.bag.reader import open_bag

pytestmark = pytest.mark.slow

PER_TICK = ['/clock', '/truth/telescope', '/truth/relative', '/truth/relative_accel', '/truth/attitude',
            '/sensors/shear', '/sensors/range', '/sensors/attitude', '/gnc/estimate', '/gnc/accel_estimate',
            '/gnc/delta_v_cmd', '/gnc/thruster_cmd']
# A fresh draw per session, printed with every result: STARSHADE_INTERRUPT_SEED=N replays one.
SEED = int(os.environ.get('STARSHADE_INTERRUPT_SEED', int.from_bytes(os.urandom(4), 'little')))
RNG = random.Random(SEED)


def _prefix_bag(bag: Bag, expect_metadata: bool = True) -> int:
    """The bag holds ticks 0..n-1 without a hole, every per-tick topic up to the last tick or two."""
    n = len(bag.clock)
    assert n > 0
    assert bag.clock == [k * 10**9 for k in range(n)], 'clock has a hole'
    for topic in PER_TICK:
        assert n - 2 <= bag.counts[topic] <= n, (topic, bag.counts[topic], n)
    return n


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_signal_mid_run_stops_everything_and_closes_the_bag(tmp_path, sig):
    tick = RNG.randint(5, 550)
    # far more ticks than are interrupted: on a loaded machine the graph runs hundreds of ticks
    # while the orchestrator stops it, and must not reach the end first (the run stops early, so
    # the length costs nothing)
    duration = 3600
    run = start_run(tmp_path, duration)
    with ClockProbe(run.domain) as probe:
        probe.wait_tick(tick, proc=run)
        time.sleep(RNG.uniform(0.0, 0.05))
        pids = run_pids(tmp_path)
        assert len(pids) == 8
        run.send_signal(sig)
        code, _, err = finish(run)
    where = f'{sig.name} at sim tick {tick} (STARSHADE_INTERRUPT_SEED={SEED})'
    assert code == 130, where
    assert f'interrupted: nodes stopped, bag closed (interrupted by {sig.name} at sim time' in err, where
    assert not run_pids(tmp_path), where
    assert not [p for p in pids if os.path.exists(f'/proc/{p}')], where
    assert (tmp_path / 'bag' / 'metadata.yaml').is_file(), where
    n = _prefix_bag(Bag(tmp_path / 'bag'))
    assert tick <= n < duration, (where, n)
    s = summary(tmp_path)
    # the statistics count a tick once both its truth messages are in: the last one may miss one
    assert s['interrupted'] and not s['completed'] and n - 1 <= s['ticks'] <= n
    assert s['partial'] and s['requirement_met'] is False and s['ticks_planned'] == duration
    print(f'{where}: {n} ticks in the bag')


@pytest.fixture(scope='module')
def startup_interrupt(tmp_path_factory):
    """SIGINT while the nodes are still starting (the recorder process exists, its bag does not)."""
    out = tmp_path_factory.mktemp('startup_interrupt')
    run = start_run(out, 600, domain=next_domain())     # no wait: stopped while it starts
    try:
        wait_pid(out, 'recorder', timeout=120)
        pids = run_pids(out)
        bag_existed = (out / 'bag').exists()
        run.send_signal(signal.SIGINT)
        code, _, err = finish(run)
    finally:
        if run.poll() is None:
            run.kill()
    return out, pids, bag_existed, code, err


def test_signal_during_start_up_leaves_no_orphans(startup_interrupt):
    out, pids, bag_existed, code, err = startup_interrupt
    assert pids and not bag_existed
    assert code == 130 and 'interrupted' in err
    assert not run_pids(out) and not [p for p in pids if os.path.exists(f'/proc/{p}')]
    assert summary(out)['interrupted']


def test_signal_during_start_up_leaves_a_readable_bag(startup_interrupt):
    out, _, _, _, _ = startup_interrupt
    assert (out / 'bag' / 'metadata.yaml').is_file()


def test_a_killed_recorder_is_restarted_and_the_bag_continues_in_a_split_file(tmp_path):
    duration = 600
    run = start_run(tmp_path, duration)
    with ClockProbe(run.domain) as probe:
        probe.wait_tick(350, proc=run)       # past the first 1 MiB chunk (~216 ticks)
        os.kill(wait_pid(tmp_path, 'recorder'), signal.SIGKILL)
        killed_at = probe.tick_s
        code, _, err = finish(run)
    assert code == 0, err[-3000:]
    assert 'warning: node recorder died (code -9)' in err
    assert not run_pids(tmp_path)
    s = summary(tmp_path)
    assert s['completed'] and [r['exit_code'] for r in s['restarts']['recorder']] == [-signal.SIGKILL]
    # one bag of two files in rosbag2's split layout, read as one bag
    info = yaml.safe_load((tmp_path / 'bag' / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['relative_file_paths'] == ['bag_0.mcap', 'bag_1.mcap']
    bag = Bag(tmp_path / 'bag')
    assert sum(bag.counts.values()) == info['message_count'] == sum(f['message_count'] for f in info['files'])
    # the gap the summary lists is exactly the ticks without truth in the bag: the dead
    # recorder's unflushed chunk and the ticks run until the orchestrator held the lockstep
    truth = set(bag.stamps['/truth/relative']) & set(bag.stamps['/truth/relative_accel'])
    missing = [k for k in range(duration) if k * 10**9 not in truth]
    (gap,) = s['recording_gaps']
    assert missing == list(range(round(gap['from_s']), round(gap['to_s']) + 1)) and gap['ticks'] == len(missing)
    assert s['ticks'] + s['unrecorded_ticks'] == duration and s['unrecorded_ticks'] == len(missing)
    assert not s['requirement_met'] and s['requirement_met_in_ticks_recorded'] is True
    # nothing is lost after the hold: the new recorder hears the tick the environment held
    (held,) = [d for d in bag.diags if d[2] == 'lockstep held']
    assert held[3]['node'] == 'recorder' and int(held[3]['tick']) == gap['to_s'] + 1
    after = [k * 10**9 for k in range(int(held[3]['tick']), duration)]
    for topic in ('/truth/relative', '/truth/relative_accel', '/gnc/estimate', '/gnc/accel_estimate',
                  '/gnc/delta_v_cmd'):
        assert sorted(t for t in bag.stamps[topic] if t >= after[0]) == after, topic
    # Lost before the kill: at most the dead recorder's pending chunk, which rosbags closes once it
    # holds more than 1 MiB of records (a message record is 31 bytes + its CDR payload).
    with open_bag(tmp_path / 'bag') as b:
        record_bytes = sum(len(m.data) + 31 for m in b.messages())
    chunk_ticks = 2**20 / (record_bytes / len(truth))
    assert killed_at - chunk_ticks - 2 <= gap['from_s'], (killed_at, gap, chunk_ticks)
    print(f"recorder killed at tick {killed_at:.0f}: ticks {gap['from_s']:.0f}..{gap['to_s']:.0f} not recorded "
          f"({gap['ticks']}; one chunk = {chunk_ticks:.0f} ticks), lockstep held {held[3]['held_s']} s "
          f"before tick {held[3]['tick']}")


def _wait_signals_held(proc: subprocess.Popen, timeout: float = 60.0) -> None:
    """Until the script's first line blocked SIGINT and SIGTERM (/proc status SigBlk): before
    it, in the interpreter's own start-up, nothing of ours runs (the documented limit)."""
    held = (1 << (signal.SIGINT - 1)) | (1 << (signal.SIGTERM - 1))
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            status = Path(f'/proc/{proc.pid}/status').read_text()
        except OSError:
            break
        blocked = int(next(ln.split()[1] for ln in status.splitlines() if ln.startswith('SigBlk:')), 16)
        if blocked & held == held:
            return
        time.sleep(0.002)
    raise AssertionError('run_formation.py never held its signals')


@pytest.mark.parametrize('delay_s', [0.0, 0.3, 1.0, 2.0, 4.0, 8.0])
def test_sigint_at_any_instant_of_start_up_ends_cleanly(tmp_path, delay_s):
    # From the script's first line (interpreter re-execs, imports, scenario, domain check, node
    # start-up) to the first ticks: one line, exit 130, no traceback anywhere, no process left,
    # and a bag, if there is one, that is readable.
    run = start_run(tmp_path, 600, domain=next_domain())     # no wait: stopped while it starts
    _wait_signals_held(run)
    time.sleep(delay_s)
    pids = run_pids(tmp_path)
    run.send_signal(signal.SIGINT)
    code, _, err = finish(run)
    where = f'SIGINT {delay_s} s after the script started'
    assert code == 130, (where, code, err[-2000:])
    assert 'Traceback' not in err, (where, err[-3000:])
    assert len([ln for ln in err.splitlines() if ln.strip()]) == 1, (where, err)
    assert err.strip().startswith(('interrupted by SIGINT before the run started', 'interrupted: nodes stopped')), where
    assert not run_pids(tmp_path) and not [p for p in pids if os.path.exists(f'/proc/{p}')], where
    for log in (tmp_path / 'logs').glob('*.log') if (tmp_path / 'logs').is_dir() else ():
        assert 'Traceback' not in log.read_text(errors='replace'), (where, log.name)
    if (tmp_path / 'bag').exists():
        Bag(tmp_path / 'bag')          # readable (raises otherwise)
        assert summary(tmp_path)['interrupted'], where
    print(f'{where}: {err.strip()}')
