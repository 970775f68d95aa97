"""A run tuned in flight (--set-at): the bag analysis lists the change and the offline re-run
replays it at the same tick, so it reproduces the recorded burns (without the replay it would not:
the start-up thresholds never fire in this run)."""
import subprocess
import sys
from pathlib import Path

from starshade_msgs_py import jsonio

SCRIPTS = Path(__file__).resolve().parents[3] / 'scripts'
TIGHT = ['--set-at', '40', 'deadband_controller.inner_threshold_m=0.1', '--set-at', '40',
         'deadband_controller.outer_threshold_m=0.2', '--set-at', '40', 'deadband_controller.targeting_radius_m=0.1']


def _script(name, *args):
    done = subprocess.run([sys.executable, str(SCRIPTS / name), *args], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]


def test_analysis_lists_and_rerun_replays_a_live_set(tmp_path):
    run = tmp_path / 'run'
    _script('run_formation.py', '--in-process', '--duration', '120', '--no-progress', '--out', str(run), *TIGHT)
    summary = jsonio.loads((run / 'summary.json').read_text())
    assert summary['burn_times_s'] and min(summary['burn_times_s']) >= 40.0
    _script('analyze_bag.py', str(run / 'bag'), '--no-plots', '--out', str(tmp_path / 'a'))
    changes = jsonio.loads((tmp_path / 'a' / 'report.json').read_text())['diagnostics']['parameter_changes']
    assert [(c['t_s'], c['key'], c['old'], c['new']) for c in changes] == [
        (40.0, 'inner_threshold_m', '0.7', '0.1'), (40.0, 'outer_threshold_m', '0.9', '0.2'),
        (40.0, 'targeting_radius_m', '0.7', '0.1')]
    _script('rerun_gnc.py', str(run / 'bag'), '--out', str(tmp_path / 'o'))
    offline = jsonio.loads((tmp_path / 'o' / 'offline.json').read_text())
    assert offline['parameter_changes_replayed'] == {'deadband_controller': 1}
    replayed = offline['controller_on_recorded_estimates']
    assert replayed['burns'] == replayed['recorded_burns'] == len(summary['burn_times_s'])
    assert replayed['ticks_with_same_decision'] == replayed['ticks']
