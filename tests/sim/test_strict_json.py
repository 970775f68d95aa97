"""Every JSON file the tools write is standard JSON: no NaN/Infinity, null where a value does not
exist. The outputs come from the real front ends (a run, its analysis and offline re-run, a one-run
campaign), and each is parsed with a parser that refuses the non-standard constants."""
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from starshade_msgs_py import jsonio

SCRIPTS = Path(__file__).resolve().parents[2] / 'scripts'


def _script(name, *args):
    done = subprocess.run([sys.executable, str(SCRIPTS / name), *args], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]


def test_dumps_writes_null_for_non_finite_and_loads_refuses_constants():
    text = jsonio.dumps({'a': math.nan, 'b': [np.float64(np.inf), -math.inf, np.int64(3)], 'c': np.array([1.5, np.nan])})
    assert jsonio.loads(text) == {'a': None, 'b': [None, None, 3], 'c': [1.5, None]}
    for constant in ('NaN', 'Infinity', '-Infinity'):
        with pytest.raises(ValueError):
            jsonio.loads(f'{{"x": {constant}}}')


def test_every_json_output_is_strict(tmp_path):
    run = tmp_path / 'run'
    # 40 s: no burn yet, so the mean drift does not exist (it was NaN before).
    _script('run_formation.py', '--in-process', '--duration', '40', '--no-progress', '--out', str(run))
    _script('analyze_bag.py', str(run / 'bag'), '--no-plots', '--out', str(tmp_path / 'analysis'))
    _script('rerun_gnc.py', str(run / 'bag'), '--out', str(tmp_path / 'offline'))
    _script('monte_carlo.py', '--no-progress', '--runs', '1', '--duration', '40', '--workers', '1',
            '--out', str(tmp_path / 'mc'))
    files = sorted(tmp_path.rglob('*.json')) + sorted(tmp_path.rglob('*.jsonl'))
    names = {f.name for f in files}
    assert {'summary.json', 'report.json', 'offline.json', 'campaign.json', 'run_0000.json'} <= names, names
    for f in files:
        text = f.read_text()
        for line in (text.splitlines() if f.suffix == '.jsonl' else [text]):
            jsonio.loads(line)
    summary = jsonio.loads((run / 'summary.json').read_text())
    assert summary['burns'] == 0 and summary['mean_drift_s'] is None
