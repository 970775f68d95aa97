"""The bag tools on bags of short real runs (the project's in-process loop, same cores and same
bag as the DDS graph): metrics against the raw truth read directly with rosbags, the burn count
against the thruster commands, verdicts of a run violating the requirement on purpose, and the
offline GNC re-run."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from starshade_sim.bag import analysis, offline

ROOT = Path(__file__).resolve().parents[2]
NS = 1_000_000_000


def _run(out: Path, duration: int, *extra: str) -> Path:
    res = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'run_formation.py'), '--in-process',
                          '--duration', str(duration), '--seed', '5', '--out', str(out), '--no-progress', *extra],
                         capture_output=True, text=True, timeout=300)
    # A run that fails is a failure of these tests, never a reason to skip them.
    assert res.returncode == 0, f'the in-process run failed ({res.returncode}): {res.stderr[-2000:]}'
    assert (out / 'bag' / 'metadata.yaml').is_file(), 'the in-process run wrote no bag'
    return out


def _raw_truth(bag: Path):
    """Independent of the tools under test: rosbags directly."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    pos, acc, thr = [], [], []
    with AnyReader([bag], default_typestore=ts) as r:
        for c, _, raw in r.messages():
            if c.topic == '/truth/relative':
                p = r.deserialize(raw, c.msgtype).pose.pose.position
                pos.append((p.x, p.y, p.z))
            elif c.topic == '/truth/relative_accel':
                a = r.deserialize(raw, c.msgtype).accel.linear
                acc.append((a.x, a.y))
            elif c.topic == '/gnc/thruster_cmd':
                thr.append(np.asarray(r.deserialize(raw, c.msgtype).data))
    return np.array(pos), np.array(acc), np.array(thr)


@pytest.fixture(scope='module')
def nominal(tmp_path_factory):
    out = _run(tmp_path_factory.mktemp('real') / 'run', 2400)
    return out, analysis.run(out / 'bag', out / 'analysis', plots=False)


def test_metrics_of_a_real_run(nominal):
    out, rep = nominal
    pos, acc, thr = _raw_truth(out / 'bag')
    r = np.hypot(pos[:, 0], pos[:, 1])
    assert rep['lateral_radius']['max_m'] == pytest.approx(r.max(), abs=1e-12)
    assert rep['lateral_radius']['time_above_s']['0.7'] == pytest.approx(float(np.sum(r > 0.7)))
    assert rep['longitudinal']['max_abs_error_m'] == pytest.approx(np.abs(pos[:, 2] - 38.8e6).max())
    nonzero = int(np.sum(np.any(thr > 0, axis=1)))
    assert nonzero >= 2
    assert rep['burn_count_check']['consistent'] and rep['burns_summary']['burns'] == nonzero
    a = np.mean(np.hypot(acc[:, 0], acc[:, 1]))
    assert rep['drift_times']['ideal_s'] == pytest.approx(4 * np.sqrt(0.7 / a))
    assert rep['verdicts']['requirement_met'] is True
    assert all(c['agree'] for c in rep['summary_check'].values())


def test_offline_rerun_reproduces_the_recording(nominal):
    out, _ = nominal
    rep = offline.run(out / 'bag', params_file=out / 'params.yaml', from_start=True)
    assert rep['ticks_compared'] == 2400
    for q in ('position_m', 'velocity_mps', 'acceleration_mps2'):
        for axis in 'xyz':
            assert rep['estimate_difference'][q][axis]['max_abs'] == 0.0
    for key in ('controller_on_recorded_estimates', 'controller_on_rerun_estimates'):
        c = rep[key]
        assert c['ticks_with_same_decision'] == c['ticks'] and c['burns'] == c['recorded_burns']
    restored = offline.run(out / 'bag')     # default: restore from the first recorded estimate
    assert restored['params_file'].endswith('params.yaml')
    assert restored['estimate_difference']['position_m']['x']['max_abs_second_half'] < 0.05


def test_violating_run(tmp_path):
    out = _run(tmp_path / 'run', 2400, '--set', 'deadband_controller.enabled=false')
    rep = analysis.run(out / 'bag', out / 'analysis', plots=False)
    pos, _, thr = _raw_truth(out / 'bag')
    assert np.hypot(pos[:, 0], pos[:, 1]).max() > 1.0
    assert rep['verdicts']['lateral_within_1m'] is False and rep['verdicts']['requirement_met'] is False
    assert rep['burns_summary']['burns'] == 0 == int(np.sum(np.any(thr > 0, axis=1)))
