"""Bad scenario files and flags, as a user mistypes them: exit code 2 and one line on stderr naming
the problem, before any node process starts or any output is written. Complements
tests/sim/run/test_scenario.py (which covers the parser's messages for one edit per rule)."""
import subprocess

import pytest
import yaml
from reliability_helpers import TIMEOUT_S, next_domain, script

from starshade_sim.run import graph, orchestrator
from starshade_sim.run.scenario import DEFAULT_SCENARIO


@pytest.fixture
def no_processes(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError(f'a process was started: {a[0] if a else k}')
    # GraphRun._start launches every node process (patching subprocess.Popen itself would also hit
    # the runs other tests have going in the background)
    monkeypatch.setattr(graph.GraphRun, '_start', refuse)


def _scenario(tmp_path, edit):
    d = yaml.safe_load(DEFAULT_SCENARIO.read_text())
    edit(d)
    f = tmp_path / 'scenario.yaml'
    f.write_text(yaml.safe_dump(d))
    return ['--scenario', str(f)]


def _params(d, node):
    return d.setdefault(node, {'ros__parameters': {}})['ros__parameters']


SET_CASES = [
    # (flags, text the one line must contain)
    (['--set', 'estimator.no_such_key=1'], 'estimator.no_such_key'),
    (['--set', 'range_sensor.sigma_3_m=far'], 'range_sensor.sigma_3_m'),
    (['--set', 'deadband_controller.inner_threshold_m=0.9'], 'deadband_controller'),         # inner == outer
    (['--set', 'deadband_controller.inner_threshold_m=1.2'], 'deadband_controller'),         # inner > outer
    (['--set', 'shear_sensor.fault.drop_fraction=1.5'], 'shear_sensor.fault.drop_fraction'),
    (['--set', 'starshade_env.lockstep.timeout_s=-1'], 'starshade_env.lockstep.timeout_s'),
    (['--set', 'estimator.input_timeout_s=[1, 2]'], 'estimator.input_timeout_s'),
    (['--set', 'estimator'], 'expected NODE.KEY=VALUE'),
    (['--set', 'estimator.input_timeout_s'], 'expected NODE.KEY=VALUE'),
    (['--duration', '0'], '--duration'),
    (['--duration', '-5'], '--duration'),
    (['--domain-id', '233'], '--domain-id'),
    (['--domain-id', '-1'], '--domain-id'),
]


@pytest.mark.parametrize('flags,needle', SET_CASES, ids=[' '.join(c[0]) for c in SET_CASES])
def test_bad_flag_exits_2_with_one_line(tmp_path, capsys, no_processes, flags, needle):
    out = tmp_path / 'out'
    assert orchestrator.main([*flags, '--out', str(out), '--no-progress']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('error: ') and needle in err[0], err
    assert not out.exists()


def test_set_for_an_unknown_node_exits_2(tmp_path, capsys, no_processes):
    out = tmp_path / 'out'
    assert orchestrator.main(['--set', 'no_such_node.x=1', '--out', str(out), '--no-progress']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'no_such_node' in err[0], err


def test_empty_scenario_file_means_all_defaults(tmp_path, capsys, no_processes):
    """Documented behaviour, not an error: an empty file overrides nothing (the run would start)."""
    f = tmp_path / 'empty.yaml'
    f.write_text('')
    with pytest.raises(AssertionError, match='a process was started'):
        orchestrator.main(['--scenario', str(f), '--out', str(tmp_path / 'out'), '--no-progress',
                           '--domain-id', str(next_domain())])


FILE_CASES = [
    ('negative dry mass', lambda d: d['/**']['ros__parameters']['mass'].update(dry_kg=-1200.0), 'mass.dry_kg'),
    ('negative propellant', lambda d: d['/**']['ros__parameters']['mass'].update(propellant_kg=-1.0),
     'mass.propellant_kg'),
    ('inner == outer', lambda d: _params(d, 'deadband_controller').update(inner_threshold_m=0.9,
                                                                          outer_threshold_m=0.9),
     'deadband_controller'),
    ('unknown key', lambda d: _params(d, 'thrust_allocator').update(min_on_tme_s=0.01),
     'thrust_allocator.min_on_tme_s'),
    ('wrong type', lambda d: _params(d, 'estimator').update(input_timeout_s='soon'), 'estimator.input_timeout_s'),
    ('list for a scalar', lambda d: _params(d, 'starshade_env').update(duration_s=[1, 2]), 'starshade_env.duration_s'),
]


@pytest.mark.parametrize('name,edit,needle', FILE_CASES, ids=[c[0] for c in FILE_CASES])
def test_bad_scenario_file_exits_2_with_one_line(tmp_path, capsys, no_processes, name, edit, needle):
    out = tmp_path / 'out'
    assert orchestrator.main([*_scenario(tmp_path, edit), '--out', str(out), '--no-progress']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not out.exists()


@pytest.mark.parametrize('name,content', [
    ('a list', '- 1\n- 2\n'), ('a scalar', 'hello\n'),
    ('tabs', 'estimator:\n\tros__parameters: {}\n'), ('binary', b'\x00\xff\xfe\x00garbage'),
    ('unclosed quote', 'estimator:\n  ros__parameters:\n    x: "abc\n')])
def test_unreadable_scenario_exits_2_with_one_line(tmp_path, capsys, no_processes, name, content):
    f = tmp_path / 'bad.yaml'
    if isinstance(content, bytes):
        f.write_bytes(content)
    else:
        f.write_text(content)
    out = tmp_path / 'out'
    assert orchestrator.main(['--scenario', str(f), '--out', str(out), '--no-progress']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(f) in err[0], err
    assert not out.exists()


def test_directory_as_scenario_and_existing_bag(tmp_path, capsys, no_processes):
    out = tmp_path / 'out'
    assert orchestrator.main(['--scenario', str(tmp_path), '--out', str(out), '--no-progress']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(tmp_path) in err[0], err
    (out / 'bag').mkdir(parents=True)
    assert orchestrator.main(['--out', str(out), '--no-progress']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'already exists' in err[0], err
    assert sorted(p.name for p in out.iterdir()) == ['bag']


def test_script_exit_2_for_a_negative_mass_file(tmp_path):
    """The user-facing script, end to end (separate interpreter, venv bootstrap)."""
    flags = _scenario(tmp_path, lambda d: d['/**']['ros__parameters']['mass'].update(dry_kg=-1.0))
    r = subprocess.run([*script('run_formation.py'), *flags, '--out', str(tmp_path / 'o'), '--no-progress'],
                       capture_output=True, text=True, timeout=TIMEOUT_S)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and 'mass.dry_kg' in r.stderr
    assert r.stdout == '' and not (tmp_path / 'o').exists()


def test_inject_fault_flags(tmp_path):
    r = subprocess.run([*script('inject_fault.py'), '--topic', '/sensors/shear', '--kind', 'wrong_length',
                        '--domain-id', '199'], capture_output=True, text=True, timeout=TIMEOUT_S)
    assert r.returncode == 2 and 'wrong_length' in r.stderr
    r = subprocess.run([*script('inject_fault.py'), '--topic', '/sensors/shear', '--kind', 'nan',
                        '--domain-id', '199', '--wait', '2'], capture_output=True, text=True, timeout=TIMEOUT_S)
    assert r.returncode == 1 and 'is a run going?' in r.stderr
