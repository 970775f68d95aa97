"""Monte Carlo campaigns: reproducibility across worker counts on a real local Dask cluster,
resume, failed runs, and the report against an independent computation from the run files."""
import json
import math
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from domains import free_domain

from starshade_msgs_py import jsonio
from starshade_sim.mc import campaign as mc
from starshade_sim.mc.report import SETTLE_S, write_report

DURATION_S = 3600.0     # long enough for steady-state drifts (after SETTLE_S) in every run
RUNS = 4
# Summary keys that measure the machine, not the run (they differ between two executions of a run).
TIMING_KEYS = frozenset({'wall_s', 'realtime_factor', 'peak_rss_mb'})


def _comparable(record):
    """A record without what measures the machine (timings, which worker ran it)."""
    summary = {k: v for k, v in record['summary'].items() if k not in TIMING_KEYS}
    rest = {k: v for k, v in record.items() if k not in ('summary', 'worker', 'wall_s', 'cpu_s')}
    return {**rest, 'summary': summary}


def _run_files(out):
    return sorted((out / 'runs').glob('run_*.json'))


@pytest.fixture(scope='module')
def campaigns(tmp_path_factory):
    """The same small campaign on a 1-worker and on a 2-worker local cluster of processes."""
    out = {}
    config = mc.CampaignConfig(runs=RUNS, duration_s=DURATION_S, seed=7)
    for workers in (1, 2):
        folder = tmp_path_factory.mktemp(f'mc{workers}')
        with mc.dask_client(workers=workers) as client:
            timing = mc.run_campaign(config, folder, client, progress=False)
        out[workers] = (config, folder, timing)
    return out


def test_run_seed_depends_on_campaign_seed_and_index_only():
    """Distinct for distinct pairs, and the same in another interpreter (other hash seed, other
    global NumPy state, other calls before it): nothing but (campaign seed, index) enters. The
    values are pinned: the seeds of a campaign are part of its results (resume refuses a folder
    whose runs were drawn with other seeds), so a change of the derivation must fail here."""
    seeds = {mc.run_seed(s, i) for s in (1, 2) for i in range(50)}
    assert len(seeds) == 100
    pinned = {(1, 3): 4010755824, (7, 2): 1009178997, (2, 0): 2834126987}
    assert {pair: mc.run_seed(*pair) for pair in pinned} == pinned
    code = ('import numpy as np; np.random.seed(99); np.random.random(5); '
            'from starshade_sim.mc import campaign as mc; [mc.run_seed(5, i) for i in range(7)]; '
            'print(mc.run_seed(7, 2), mc.run_seed(1, 3), mc.run_seed(2, 0))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True,
                         env={**os.environ, 'PYTHONHASHSEED': '12345'}).stdout.split()
    assert [int(x) for x in out] == [pinned[(7, 2)], pinned[(1, 3)], pinned[(2, 0)]]


def test_same_results_with_one_and_two_workers(campaigns):
    (_, one, t1), (_, two, t2) = campaigns[1], campaigns[2]
    assert t1['workers'] == 1 and t2['workers'] == 2
    assert t1['runs_executed'] == t2['runs_executed'] == RUNS and t2['runs_failed'] == 0
    files1, files2 = _run_files(one), _run_files(two)
    assert [f.name for f in files1] == [f'run_{i:04d}.json' for i in range(RUNS)] == [f.name for f in files2]
    records2 = [json.loads(f.read_text()) for f in files2]
    assert {r['worker'] for r in records2} == {'0', '1'}, 'both workers should have run something'
    for f1, r2 in zip(files1, records2):
        r1 = json.loads(f1.read_text())
        assert r1['error'] is None and r1['summary']['burns'] >= 2
        assert _comparable(r1) == _comparable(r2)
    # Each run's drawn dispersions are saved with it and are those of its derived seed.
    r = records2[2]
    assert r['seed'] == mc.run_seed(7, 2) == r['run_info']['seed']
    assert r['run_info']['dispersions']['starshade_env']['dispersion.propellant_mass_error_kg'] != 0.0


def test_resume_skips_completed_runs_and_refuses_another_campaign(campaigns):
    config, folder, _ = campaigns[2]
    before = {f.name: f.stat().st_mtime_ns for f in _run_files(folder)}
    (folder / 'runs' / 'run_0001.json').unlink()        # as if interrupted before run 1 was written
    grown = replace(config, runs=RUNS + 1)
    with mc.dask_client(workers=1) as client:
        timing = mc.run_campaign(grown, folder, client, progress=False)
    assert (timing['runs_executed'], timing['runs_skipped']) == (2, RUNS - 1)
    after = {f.name: f.stat().st_mtime_ns for f in _run_files(folder)}
    assert set(after) == {f'run_{i:04d}.json' for i in range(RUNS + 1)}
    assert all(after[n] == before[n] for n in before if n != 'run_0001.json')
    assert mc.load_config(folder) == grown          # what --report-only rebuilds the report from
    with pytest.raises(mc.CampaignError, match='seed'):
        mc.check_resume(replace(config, seed=8), folder)


def _fail_run_one(spec):
    """A run function whose run 1 raises on the worker (the task itself fails)."""
    if spec.index == 1:
        raise RuntimeError('injected failure')
    return mc.execute_run(spec)


def test_failed_runs_are_recorded_and_the_campaign_goes_on(tmp_path):
    from distributed import Client
    config = mc.CampaignConfig(runs=3, duration_s=60.0, seed=3)
    with Client(processes=False, n_workers=1, threads_per_worker=1, dashboard_address=':0') as client:
        timing = mc.run_campaign(config, tmp_path, client, run_fn=_fail_run_one, progress=False)
    assert timing['runs_failed'] == 1 and timing['runs_executed'] == 3
    records = [json.loads(f.read_text()) for f in _run_files(tmp_path)]
    assert [r['error'] is None for r in records] == [True, False, True]
    assert 'injected failure' in records[1]['error']
    report = write_report(tmp_path, config, mc.collect(config, tmp_path))
    assert report['runs']['completed'] == 2 and report['runs']['failed'][0]['index'] == 1
    assert not report['requirements']['all_runs_met']


def test_a_run_that_raises_inside_returns_its_error():
    spec = mc.RunSpec(index=0, seed=1, duration_s=10.0, scenario=None,
                      overrides=(('starshade_env', 'formation.distance_m', -5.0),))
    record = mc.execute_run(spec)
    assert 'formation.distance_m' in record['error'] and 'summary' not in record
    assert not mc.is_complete(record)


def test_a_run_on_a_warm_worker_equals_the_run_in_a_fresh_process():
    """A worker process keeps what its runs share (the parsed scenario, the ephemeris table, the
    telescope orbit): a run after another one gives the record, every key and value, that the
    same run gives alone in a new interpreter."""
    spec = mc.RunSpec(index=3, seed=mc.run_seed(7, 3), duration_s=120.0, scenario=None)
    mc.execute_run(replace(spec, index=2, seed=mc.run_seed(7, 2), duration_s=60.0))
    warm = mc.execute_run(spec)
    code = ('from starshade_msgs_py import jsonio; from starshade_sim.mc import campaign as mc; '
            f'print(jsonio.dumps(mc.execute_run(mc.RunSpec(index=3, seed={spec.seed}, duration_s=120.0, '
            'scenario=None))))')
    fresh = jsonio.loads(subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                                      check=True).stdout)
    assert warm['error'] is None and set(warm) == set(fresh) and set(warm['summary']) == set(fresh['summary'])
    assert _comparable(jsonio.loads(jsonio.dumps(warm))) == _comparable(fresh)


def test_report_matches_an_independent_computation_from_the_run_files(campaigns):
    config, folder, _ = campaigns[1]
    report = write_report(folder, config, mc.collect(config, folder))
    assert json.loads((folder / 'campaign.json').read_text())['runs']['completed'] == RUNS
    assert (folder / 'campaign.md').read_text().count('plots/') == 7
    assert all((folder / 'plots' / f'{n}.png').stat().st_size > 1000 for n in
               ('requirements', 'max_lateral', 'drift_histogram', 'drift_vs_ideal', 'delta_v', 'sensitivity',
                'convergence'))

    runs = [json.loads(f.read_text()) for f in _run_files(folder)][:RUNS]
    nominal, corrected, loss, mass = [], [], [], []
    for r in runs:
        s = r['summary']
        t = np.array(s['burn_times_s'])
        for drift, reason in zip(np.diff(t), s['burn_reasons'][1:]):
            (corrected if reason == 'outer' else nominal).append(drift)
        loss.append(s['ideal_drift_s'] - np.mean([d for d, start, reason in zip(np.diff(t), t, s['burn_reasons'][1:])
                                                  if reason == 'inner' and start >= SETTLE_S]))
        mass.append(r['run_info']['dispersions']['starshade_env']['dispersion.propellant_mass_error_kg'])
    hours = DURATION_S / 3600.0
    assert report['requirements']['both_met'] == sum(r['summary']['max_lateral_m'] <= 1.0 and
                                                     r['summary']['max_abs_longitudinal_m'] <= 250e3 for r in runs)
    assert report['drift']['nominal']['n'] == len(nominal)
    assert report['drift']['after_correction']['n'] == len(corrected)
    assert report['drift']['pooled_mean_s'] == pytest.approx(np.mean(nominal + corrected))
    assert report['max_lateral_m']['max'] == max(r['summary']['max_lateral_m'] for r in runs)
    dv = [r['summary']['delta_v_total_mps'] for r in runs]
    assert report['delta_v_mps']['per_run']['mean'] == pytest.approx(np.mean(dv))
    assert report['delta_v_mps']['per_hour']['mean'] == pytest.approx(np.mean(dv) / hours)
    assert report['burns']['correction_total'] == sum(r['summary']['correction_burns'] for r in runs)
    mass_feature = next(f for f in report['sensitivity']['correlation']['features'] if f['factor'] == 'mass_knowledge')
    assert mass_feature['r']['steady'] == pytest.approx(np.corrcoef(mass, loss)[0, 1])
    conv = report['convergence']
    assert conv['n'] == list(range(1, RUNS + 1))
    assert conv['mean_of_run_means_s'][-1] == pytest.approx(np.mean([r['summary']['mean_drift_s'] for r in runs]))
    assert math.isclose(conv['max_lateral_m'][-1], report['max_lateral_m']['max'])


def test_sensitivity_variants_zero_one_factor_and_keep_the_seeds(tmp_path):
    config = mc.CampaignConfig(runs=3, duration_s=60.0, seed=5, sensitivity=True, sensitivity_runs=2)
    specs = mc.plan(config, tmp_path)
    variants = {s.variant for s in specs}
    assert variants == {mc.BASELINE, mc.NO_DISPERSIONS, *(f'no_{f}' for f in mc.dispersions.FACTORS)}
    mass = [s for s in specs if s.variant == 'no_mass_knowledge']
    assert [s.seed for s in mass] == [mc.run_seed(5, i) for i in range(2)]
    assert mass[0].overrides == (('dispersions', 'propellant_mass_3sigma_kg', 0.0),)
    record = mc.execute_run(mass[0])
    drawn = record['run_info']['dispersions']['starshade_env']
    assert drawn['dispersion.propellant_mass_error_kg'] == 0.0
    assert drawn['dispersion.thrust_magnitude_bias_unknown'][0] != 0.0
    assert mc.run_path(tmp_path, mass[0]) == tmp_path / 'sensitivity' / 'no_mass_knowledge' / 'run_0000.json'


@pytest.mark.slow
def test_dds_mode_runs_the_node_graph_on_its_own_domain_and_matches_inprocess(tmp_path):
    base = free_domain()       # worker slot 0 of a LocalCluster runs on domain_base itself
    config = mc.CampaignConfig(runs=1, duration_s=60.0, seed=11, mode='dds', domain_base=base)
    with mc.dask_client(workers=1) as client:
        timing = mc.run_campaign(config, tmp_path, client, progress=False)
    assert timing['runs_failed'] == 0
    dds = json.loads((tmp_path / 'runs' / 'run_0000.json').read_text())
    assert dds['summary']['mode'] == 'dds' and dds['summary']['domain_id'] == base
    assert (tmp_path / 'runs' / 'run_0000.dds' / 'summary.json').is_file()
    inprocess = mc.execute_run(replace(mc.plan(config, tmp_path)[0], mode='inprocess'))
    assert dds['run_info'] == json.loads(json.dumps(inprocess['run_info']))
    for key in ('max_lateral_m', 'max_abs_longitudinal_m', 'burn_times_s', 'delta_v_total_mps', 'propellant_used_kg'):
        assert dds['summary'][key] == pytest.approx(inprocess['summary'][key], rel=1e-12), key
