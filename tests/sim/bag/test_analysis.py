"""Bag analysis against independent computations from the synthetic run's raw truth."""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import synthbag

from starshade_sim.bag import analysis

ROOT = Path(__file__).resolve().parents[3]
N_TICKS = 4000
NS = 1_000_000_000


@pytest.fixture(scope='module')
def good(tmp_path_factory):
    run = synthbag.simulate(N_TICKS, perturb_every=2)
    d = tmp_path_factory.mktemp('good')
    bag = synthbag.write_bag(run, d / 'bag')
    report = analysis.run(bag, d / 'analysis')
    return run, bag, report


def test_lateral_and_longitudinal_metrics(good):
    run, _, rep = good
    r = np.hypot(run.pos[:, 0], run.pos[:, 1])
    assert rep['lateral_radius']['max_m'] == pytest.approx(r.max(), abs=1e-12)
    assert rep['lateral_radius']['max_at_s'] == pytest.approx(float(np.argmax(r)))
    for thr in (0.7, 0.9, 1.0):
        assert rep['lateral_radius']['time_above_s'][f'{thr:g}'] == pytest.approx(float(np.sum(r > thr)))
    dz = np.abs(run.pos[:, 2] - synthbag.DISTANCE_M)
    assert rep['longitudinal']['max_abs_error_m'] == pytest.approx(dz.max(), rel=1e-12)
    assert rep['longitudinal']['distance_source'].startswith('summary.json')
    assert rep['verdicts'] == {'lateral_within_1m': True, 'longitudinal_within_250km': True,
                               'requirement_met': True, 'data_complete': True}


def test_burns_and_delta_v(good):
    run, _, rep = good
    assert len(run.burns) >= 6 and any(b.reason == 'outer' for b in run.burns)
    nonzero = int(np.sum(np.any(run.thruster > 0, axis=1)))
    check = rep['burn_count_check']
    assert check['burns'] == len(run.burns) == nonzero == check['nonzero_thruster_cmds']
    assert check['consistent']
    assert rep['burns_summary']['correction'] == sum(b.reason == 'outer' for b in run.burns)
    for got, want in zip(rep['burns'], run.burns):
        assert got['t_s'] == pytest.approx(want.k)
        assert got['reason'] == {'inner': 'nominal', 'outer': 'correction'}[want.reason]
        assert got['lateral_dv_mps'] == pytest.approx(np.linalg.norm(want.dv[:2]), rel=1e-9)
        assert got['longitudinal_dv_mps'] == pytest.approx(want.dv[2], rel=1e-9, abs=1e-15)
        assert got['propellant_kg'] == pytest.approx(want.propellant_kg, rel=1e-9)
        assert got['executed_start_s'] == pytest.approx(want.k + 1)
        assert got['realised_dv_mps'] == pytest.approx(list(want.dv_real), rel=1e-9, abs=1e-15)
        assert got['total_on_time_s'] == pytest.approx(run.thruster[want.k].sum())
    assert rep['delta_v']['propellant_kg'] == pytest.approx(sum(b.propellant_kg for b in run.burns))
    assert rep['delta_v']['lateral_commanded_mps'] == pytest.approx(
        sum(np.linalg.norm(b.dv[:2]) for b in run.burns))


def test_drift_times_against_ideal(good):
    run, _, rep = good
    ks = np.array([b.k for b in run.burns], dtype=float)
    d = np.diff(ks)
    after_corr = np.array([b.reason == 'outer' for b in run.burns[:-1]])
    ended_corr = np.array([b.reason == 'outer' for b in run.burns[1:]])
    dr = rep['drift_times']
    assert dr['all']['mean'] == pytest.approx(d.mean())
    assert (dr['all']['min'], dr['all']['max']) == (d.min(), d.max())
    assert dr['after_correction']['mean'] == pytest.approx(d[after_corr].mean())
    assert dr['after_nominal']['mean'] == pytest.approx(d[~after_corr].mean())
    assert dr['ended_by_correction']['count'] == int(ended_corr.sum())
    a = np.mean(np.hypot(run.acc[:, 0], run.acc[:, 1]))
    assert dr['ideal_s'] == pytest.approx(4 * math.sqrt(0.7 / a), rel=1e-12)


def test_estimation_errors(good):
    run, _, rep = good
    for key, est, true, sig in (('position_m', run.est_pos, run.pos, run.sig_pos),
                                ('velocity_mps', run.est_vel, run.vel, run.sig_vel),
                                ('acceleration_mps2', run.est_acc, run.acc, run.sig_acc)):
        blk = rep['estimation_error'][key]
        assert blk['samples'] == N_TICKS
        err = est - true
        for i, axis in enumerate('xyz'):
            assert blk[axis]['max_abs'] == pytest.approx(np.abs(err[:, i]).max(), rel=1e-9)
            assert blk[axis]['rms'] == pytest.approx(np.sqrt(np.mean(err[:, i] ** 2)), rel=1e-9)
            assert blk[axis]['median_3sigma'] == pytest.approx(3 * sig[i], rel=1e-12)
            assert blk[axis]['fraction_within_3sigma'] == pytest.approx(
                np.mean(np.abs(err[:, i]) <= 3 * sig[i]))
    # The synthetic spikes put a few position samples outside 3σ: the fraction is really checked.
    assert rep['estimation_error']['position_m']['x']['fraction_within_3sigma'] < 1.0


def test_diagnostics_counts(good):
    run, _, rep = good
    d = rep['diagnostics']
    want = {}
    for _, topic, reason in run.rejected:
        want[f'{topic}: {reason}'] = want.get(f'{topic}: {reason}', 0) + 1
    assert d['rejected'] == want
    assert d['faults_total'] == len(run.faults)
    assert d['faults'][0]['status'] == 'ERROR starshade_env: lockstep timeout: coasting without a burn'
    assert d['status_levels']['ERROR'] == len(run.faults)


def test_report_files_and_plots(good):
    _, bag, rep = good
    out = bag.parent / 'analysis'
    on_disk = json.loads((out / 'report.json').read_text())
    assert on_disk['verdicts'] == rep['verdicts']
    md = (out / 'report.md').read_text()
    assert 'PASS' in md and '## Drift times between burns' in md
    names = {'lateral_trajectory.png', 'radius_vs_time.png', 'drift_histogram.png',
             'longitudinal_error.png', 'estimation_errors.png', 'thruster_on_times.png'}
    assert set(rep['plots']) == names
    for n in names:
        assert (out / n).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_violating_run_verdicts(tmp_path):
    # Controller disabled and a 300 km longitudinal offset: both requirements fail.
    run = synthbag.simulate(2500, controller=False, z_offset=300e3)
    bag = synthbag.write_bag(run, tmp_path / 'bag', summary=False)
    rep = analysis.run(bag, tmp_path / 'out', distance_m=synthbag.DISTANCE_M, plots=False)
    r = np.hypot(run.pos[:, 0], run.pos[:, 1])
    assert r.max() > 1.0
    assert rep['verdicts'] == {'lateral_within_1m': False, 'longitudinal_within_250km': False,
                               'requirement_met': False, 'data_complete': True}
    assert rep['burn_count_check']['burns'] == 0 == rep['burn_count_check']['nonzero_thruster_cmds']
    assert rep['lateral_radius']['time_above_s']['1'] == pytest.approx(float(np.sum(r > 1.0)))
    assert rep['longitudinal']['distance_source'] == '--distance'


def test_burn_count_mismatch_is_reported(tmp_path):
    run = synthbag.simulate(1500)
    assert run.burns
    run.thruster[run.burns[0].k] = 0.0      # the allocator "dropped" the first burn
    bag = synthbag.write_bag(run, tmp_path / 'bag')
    rep = analysis.run(bag, tmp_path / 'out', plots=False)
    assert not rep['burn_count_check']['consistent']
    assert any('burn count mismatch' in n for n in rep['notes'])


def test_sqlite3_bag_and_distance_guess(tmp_path):
    run = synthbag.simulate(1500)
    bag = synthbag.write_bag(run, tmp_path / 'bag', storage='sqlite3', summary=False)
    assert list(bag.glob('*.db3'))
    rep = analysis.run(bag, tmp_path / 'out', plots=False)
    assert rep['bag']['kind'] == 'rosbag2'
    # 1 km offset from 38.8 Mm: rounding the first true z to 100 km recovers d exactly.
    assert rep['longitudinal']['nominal_distance_m'] == synthbag.DISTANCE_M
    assert 'guess' in rep['longitudinal']['distance_source']
    assert rep['drift_times']['targeting_radius_source'].startswith('default')
    r = np.hypot(run.pos[:, 0], run.pos[:, 1])
    assert rep['lateral_radius']['max_m'] == pytest.approx(r.max())


def test_cli(good, tmp_path):
    _, bag, _ = good
    res = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'analyze_bag.py'), str(bag),
                          '--out', str(tmp_path / 'o'), '--no-plots'], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert 'requirement met' in res.stdout
    assert (tmp_path / 'o' / 'report.md').is_file()
    bad = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'analyze_bag.py'), str(tmp_path / 'nope'),
                          '--out', str(tmp_path / 'o2')], capture_output=True, text=True)
    assert bad.returncode == 1
    assert 'Traceback' not in bad.stderr and len(bad.stderr.strip().splitlines()) == 1


def test_diagnostics_group_statuses_that_differ_only_in_numbers():
    st = [analysis.Status(k * NS, 1, 'estimator', f'rejected /sensors/shear: innovation gate (NIS {k * 3.7:.3g})',
                          {'topic': '/sensors/shear', 'reason': f'innovation gate (NIS {k * 3.7:.3g})'})
          for k in range(1, 6)]
    st += [analysis.Status(9 * NS, 1, 'estimator', 'no /sensors/range message this tick',
                           {'topic': '/sensors/range', 'reason': 'input timeout'})]
    data = analysis.RunData('x', 'rosbag2', None, {}, {}, statuses=st)
    d = analysis.diagnostics_summary(data)
    assert d['rejected'] == {'/sensors/shear: innovation gate (NIS #)': 5}
    assert d['faults'] == [{'status': 'WARN estimator: no /sensors/range message this tick', 'count': 1, 'first_t_s': 9.0}]
    assert d['status_levels'] == {'WARN': 6}


def test_distance_from_run_params_when_the_summary_lacks_it(tmp_path):
    # An interrupted run: summary.json without the distance, params.yaml with the recorder's.
    run = synthbag.simulate(600)
    bag = synthbag.write_bag(run, tmp_path / 'bag', summary=False)
    (tmp_path / 'summary.json').write_text(json.dumps({'completed': False}))
    (tmp_path / 'params.yaml').write_text(
        'recorder:\n  ros__parameters:\n    formation_distance_m: 38750000.0\n    targeting_radius_m: 0.6\n')
    rep = analysis.run(bag, tmp_path / 'out', plots=False)
    assert rep['longitudinal']['nominal_distance_m'] == 38.75e6
    assert rep['longitudinal']['distance_source'] == 'params.yaml recorder formation_distance_m'
    assert rep['longitudinal']['max_abs_error_m'] == pytest.approx(np.abs(run.pos[:, 2] - 38.75e6).max())
    assert rep['drift_times']['targeting_radius_m'] == 0.6
