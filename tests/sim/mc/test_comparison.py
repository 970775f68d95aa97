"""Paired trade studies (starshade_sim.mc.comparison and monte_carlo.py --compare): the paired
statistics against scipy's paired t-test and the closed-form interval, common random numbers
between the two sides, strict JSON, per-side records, resume and bit-for-bit reproducibility."""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from starshade_sim.mc.comparison import METRICS, paired_t, run_metrics
from starshade_sim.run.inprocess import run_inprocess
from starshade_sim.run.scenario import load_scenario
from starshade_sim.run.setup import prepare_run

ROOT = Path(__file__).resolve().parents[3]
SCRIPT = ROOT / 'scripts' / 'monte_carlo.py'
DEFAULT = ROOT / 'src' / 'starshade_sim' / 'scenarios' / 'worst_case.yaml'
IMPROVED = ROOT / 'src' / 'starshade_sim' / 'scenarios' / 'improved.yaml'


def test_paired_t_matches_scipy_and_the_closed_form():
    rng = np.random.default_rng(4)
    a = rng.normal(850.0, 20.0, 25)
    b = a + rng.normal(3.0, 5.0, 25)
    r = paired_t(a, b)
    ref = stats.ttest_rel(b, a)
    assert r['p_value'] == pytest.approx(ref.pvalue, rel=1e-12)
    d = b - a
    half = stats.t.ppf(0.975, d.size - 1) * d.std(ddof=1) / math.sqrt(d.size)
    assert r['diff_ci95'] == pytest.approx([d.mean() - half, d.mean() + half], rel=1e-12)
    assert r['diff_mean'] == pytest.approx(d.mean()) and r['a_mean'] == pytest.approx(a.mean())
    # scipy's own interval of the paired test (the one-sample t-test of the differences)
    lo, hi = stats.ttest_1samp(d, 0.0).confidence_interval(0.95)
    assert r['diff_ci95'] == pytest.approx([lo, hi], rel=1e-12)


def test_paired_t_degenerate_cases():
    same = paired_t(np.ones(5), np.ones(5))
    assert same['diff_ci95'] == [0.0, 0.0] and same['p_value'] == 1.0
    shifted = paired_t(np.zeros(4), np.full(4, 2.0))
    assert shifted['diff_ci95'] == [2.0, 2.0] and shifted['p_value'] == 0.0
    one = paired_t(np.array([1.0]), np.array([2.0]))
    assert one['diff_ci95'] is None and one['p_value'] is None and one['diff_mean'] == 1.0


def test_run_metrics_are_per_hour_and_null_when_undefined():
    summary = {'ticks': 7200, 'max_lateral_m': 0.8, 'mean_drift_s': 840.0, 'delta_v_total_mps': 0.1,
               'propellant_used_kg': 0.12, 'correction_burns': 1, 'requirement_met': True,
               'burn_times_s': [100.0, 900.0, 1900.0, 2750.0], 'burn_reasons': ['outer', 'inner', 'inner', 'inner']}
    m = run_metrics(summary)
    assert set(m) == set(METRICS)
    assert m['delta_v_per_hour_mps'] == pytest.approx(0.05) and m['propellant_per_hour_kg'] == pytest.approx(0.06)
    assert m['steady_state_drift_s'] == 850.0          # only the drift starting after 1800 s
    assert m['requirement_met'] == 1.0
    short = dict(summary, burn_times_s=[100.0], burn_reasons=['inner'], mean_drift_s=float('nan'))
    assert run_metrics(short)['steady_state_drift_s'] is None and run_metrics(short)['mean_drift_s'] is None


def test_both_sides_of_a_run_share_every_random_number():
    """Run i of A (the seeds' allocator) and of B (with predict_attitude) draw the same per-run
    dispersions, and their trajectories are identical up to the first burn: every sensor stream
    drew the same numbers. After it they differ only through what the switch changes."""
    a_scn = load_scenario(DEFAULT)
    b_scn = a_scn.with_params('thrust_allocator', predict_attitude=True)
    tracks = {}
    for name, scn in (('a', a_scn), ('b', b_scn)):
        setup = prepare_run(scn, 123, 900.0)
        positions, burns = [], []

        def observe(truth, estimate, command, estimator, positions=positions, burns=burns):
            positions.append(np.array(truth.relative.position))
            if command.is_burn:
                burns.append(truth.stamp_ns)
        run_inprocess(setup, observer=observe)
        tracks[name] = (setup.drawn, np.array(positions), burns)
    (drawn_a, pa, ba), (drawn_b, pb, bb) = tracks['a'], tracks['b']
    assert json.dumps(drawn_a, sort_keys=True) == json.dumps(drawn_b, sort_keys=True)
    assert ba and ba[0] == bb[0]
    thrust = int(ba[0] // 1_000_000_000) + 1        # the burn starts about one tick after the command
    assert np.array_equal(pa[:thrust], pb[:thrust])
    assert not np.array_equal(pa[thrust + 1:], pb[thrust + 1:])


def _run(*args):
    return subprocess.run([sys.executable, str(SCRIPT), '--no-progress', *args], capture_output=True, text=True,
                          timeout=600)


def test_cli_compare_writes_strict_json_records_resumes_and_reproduces(tmp_path):
    out = tmp_path / 'cmp'
    args = ['--compare', str(DEFAULT), str(IMPROVED), '--runs', '2', '--duration', '300', '--workers', '1']
    first = _run(*args, '--out', str(out))
    assert first.returncode == 0, first.stderr
    text = (out / 'comparison.json').read_text()
    report = json.loads(text, parse_constant=lambda c: pytest.fail(f'non-strict JSON constant {c}'))
    assert report['runs'] == 2 and report['paired_runs'] == 2
    assert report['a']['scenario'] == str(DEFAULT) and report['b']['scenario'] == str(IMPROVED)
    assert set(report['metrics']) >= set(METRICS)
    for m in report['metrics'].values():
        assert set(m) >= {'a_mean', 'b_mean', 'diff_mean', 'diff_ci95', 'p_value'}
    # 300 s runs have no drift starting after the 1800 s settling time: null, not NaN
    assert report['metrics']['steady_state_drift_s']['diff_mean'] is None
    for side in ('a', 'b'):
        for i in range(2):
            record = json.loads((out / side / 'runs' / f'run_{i:04d}.json').read_text())
            assert record['error'] is None and record['index'] == i
    a0 = json.loads((out / 'a' / 'runs' / 'run_0000.json').read_text())
    b0 = json.loads((out / 'b' / 'runs' / 'run_0000.json').read_text())
    assert a0['seed'] == b0['seed'] and a0['run_info']['dispersions'] == b0['run_info']['dispersions']
    assert (out / 'comparison.md').is_file()
    assert all((out / 'plots' / f'paired_{name}.png').is_file() for name in METRICS)
    again = _run(*args, '--out', str(out))
    assert again.returncode == 0 and again.stdout.count('0 runs executed (2 already done)') == 2, again.stdout
    other = tmp_path / 'cmp2'
    assert _run(*args, '--out', str(other)).returncode == 0
    assert json.loads((other / 'comparison.json').read_text())['metrics'] == report['metrics']
    assert _run('--compare', str(DEFAULT), '--out', str(tmp_path / 'x')).returncode == 2
    assert _run(*args, '--sensitivity', '--out', str(tmp_path / 'y')).returncode == 2
