"""Every command line refuses a bad flag the same way: exit code 2, one line on stderr naming the
flag, and nothing written (no output directory). tests/reliability/test_bad_inputs.py covers the
scenario and --set values of run_formation.py; this covers the remaining flags of each script."""
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from starshade_sim.bag import analysis
from starshade_sim.run import graph, orchestrator

SCRIPTS = Path(__file__).resolve().parents[3] / 'scripts'


@pytest.fixture
def no_processes(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError('a node process was started')
    monkeypatch.setattr(graph.GraphRun, '_start', refuse)


def _one_line(err: str, needle: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], lines


RUN_CASES = [
    (['--seed', '-1'], '--seed'),
    (['--seed', str(2 ** 63)], '--seed'),
    (['--duration', 'nan'], '--duration'),
    (['--duration', 'inf'], '--duration'),
    (['--composed', '--in-process'], '--composed'),
    (['--foxglove', '70000'], '--foxglove'),
]


@pytest.mark.parametrize('flags,needle', RUN_CASES, ids=[' '.join(c[0]) for c in RUN_CASES])
@pytest.mark.parametrize('mode', [[], ['--in-process']], ids=['dds', 'in-process'])
def test_run_formation_refuses_before_writing(tmp_path, capsys, no_processes, flags, needle, mode):
    out = tmp_path / 'out'
    assert orchestrator.main([*flags, *mode, '--out', str(out), '--no-progress']) == 2
    _one_line(capsys.readouterr().err, needle)
    assert not out.exists()


def test_run_formation_refuses_a_file_as_output_directory(tmp_path, capsys, no_processes):
    out = tmp_path / 'out'
    out.write_text('not a directory')
    assert orchestrator.main(['--out', str(out), '--no-progress', '--in-process']) == 2
    _one_line(capsys.readouterr().err, '--out')
    assert out.read_text() == 'not a directory'


def test_run_formation_refuses_a_foxglove_port_in_use(tmp_path, capsys, no_processes):
    out = tmp_path / 'out'
    with socket.socket() as listener:
        listener.bind(('127.0.0.1', 0))
        listener.listen()
        assert orchestrator.main(['--foxglove', str(listener.getsockname()[1]), '--out', str(out),
                                  '--no-progress']) == 2
    _one_line(capsys.readouterr().err, '--foxglove')
    assert not out.exists()


def test_run_formation_script_seed_minus_one(tmp_path):
    """The README's promise through the real script: exit 2, one line, no directory."""
    out = tmp_path / 'out'
    r = subprocess.run([sys.executable, str(SCRIPTS / 'run_formation.py'), '--seed', '-1', '--out', str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    _one_line(r.stderr, '--seed')
    assert not out.exists() and r.stdout == ''


MC_CASES = [
    (['--seed', '-1'], '--seed'),
    (['--seed', str(2 ** 63)], '--seed'),
    (['--duration', 'nan'], '--duration'),
    (['--runs', '0'], '--runs'),
    (['--workers', '0'], '--workers'),
    (['--mode', 'dds', '--domain-base', '232', '--workers', '2'], '--domain-base'),
    (['--mode', 'dds', '--domain-base', '-1'], '--domain-base'),
    (['--memory-limit', 'lots'], '--memory-limit'),
    (['--set', 'thrust_allocator.min_on_time_s=-1'], 'min_on_time_s'),
    (['--set', 'estimator'], 'expected NODE.KEY=VALUE'),
]


@pytest.mark.parametrize('flags,needle', MC_CASES, ids=[' '.join(c[0]) for c in MC_CASES])
def test_monte_carlo_refuses_before_writing(tmp_path, flags, needle):
    out = tmp_path / 'mc'
    r = subprocess.run([sys.executable, str(SCRIPTS / 'monte_carlo.py'), '--no-progress', *flags, '--out', str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    _one_line(r.stderr, needle)
    assert not out.exists()


ANALYSIS_CASES = [
    (['--distance', '-1'], '--distance'),
    (['--distance', 'nan'], '--distance'),
    (['--targeting-radius', '0'], '--targeting-radius'),
    (['--targeting-radius', 'inf'], '--targeting-radius'),
]


@pytest.mark.parametrize('flags,needle', ANALYSIS_CASES, ids=[' '.join(c[0]) for c in ANALYSIS_CASES])
def test_analyze_bag_refuses_bad_flags_before_writing(tmp_path, capsys, flags, needle):
    out = tmp_path / 'analysis'
    assert analysis.main([str(tmp_path / 'bag'), *flags, '--out', str(out)]) == 2
    _one_line(capsys.readouterr().err, needle)
    assert not out.exists()


def test_analyze_bag_writes_nothing_for_a_missing_bag(tmp_path, capsys):
    out = tmp_path / 'analysis'
    assert analysis.main([str(tmp_path / 'no_such_bag'), '--out', str(out)]) == 1
    _one_line(capsys.readouterr().err, 'no_such_bag')
    assert not out.exists()


@pytest.mark.parametrize('content,needle', [
    ('deadband_controller: {ros__parameters: {targeting_radius_m: -1.0}}', 'targeting_radius_m'),
    ('deadband_controller: [unclosed', '--params'),
], ids=['invalid-value', 'not-yaml'])
def test_rerun_gnc_refuses_a_bad_params_file_before_reading_the_bag(tmp_path, capsys, content, needle):
    from starshade_sim.bag import offline
    params = tmp_path / 'params.yaml'
    params.write_text(content)
    # the bag does not exist: a bad parameter file must be reported first, as bad input
    assert offline.main([str(tmp_path / 'no_bag'), '--params', str(params)]) == 2
    _one_line(capsys.readouterr().err, needle)
