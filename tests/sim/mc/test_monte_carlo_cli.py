"""scripts/monte_carlo.py end to end: a tiny campaign, its report, resume, and refusing to mix two
campaigns in one directory."""
import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[3] / 'scripts' / 'monte_carlo.py'


def _run(*args):
    return subprocess.run([sys.executable, str(SCRIPT), '--no-progress', *args], capture_output=True, text=True,
                          timeout=300)


def test_cli_campaign_report_resume_and_refusal(tmp_path):
    out = tmp_path / 'mc'
    first = _run('--runs', '2', '--duration', '120', '--workers', '1', '--out', str(out))
    assert first.returncode == 0, first.stderr
    report = json.loads((out / 'campaign.json').read_text())
    assert report['runs']['completed'] == 2 and report['requirements']['both_met'] == 2
    assert 'lateral ≤ 1 m met | 2 / 2' in (out / 'campaign.md').read_text()
    again = _run('--runs', '2', '--duration', '120', '--workers', '1', '--out', str(out))
    assert again.returncode == 0 and '0 runs executed (2 already done)' in again.stdout
    other = _run('--runs', '2', '--duration', '60', '--workers', '1', '--out', str(out))
    assert other.returncode == 2 and 'different campaign' in other.stderr
    assert _run('--out', str(out), '--report-only').returncode == 0
    assert _run('--seed', '-1', '--out', str(tmp_path / 'x')).returncode == 2
