"""A bad scenario stops the run before anything starts, with one line naming the key and exit 2."""
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from starshade_sim.mc.campaign import parse_override
from starshade_sim.run.orchestrator import _apply_sets, main
from starshade_sim.run.scenario import DEFAULT_SCENARIO, ScenarioError, load_scenario, parse_scenario
from starshade_sim.run.setup import prepare_run

ROOT = Path(__file__).resolve().parents[3]


def _default():
    return yaml.safe_load(DEFAULT_SCENARIO.read_text())


def test_default_scenario_loads_and_fills_defaults():
    s = load_scenario()
    env = s.params('starshade_env')
    assert env['formation.distance_m'] == 38.8e6
    # '/**' entries reach every node that declares them and only those
    assert s.params('thrust_allocator')['thrusters.force_n'] == 22.0
    assert 'thrusters.force_n' not in s.raw.get('shear_sensor', {})


# Every addition beyond the seeds: (node, key) of its switch (README "Beyond the seeds").
ADDITIONS = (('thrust_allocator', 'predict_attitude'), ('deadband_controller', 'calibration.enabled'),
             ('estimator', 'estimate_delta_v_scale'), ('estimator', 'sensor_delay_compensation.enabled'))


def test_default_is_the_seeds_system_and_improved_turns_every_addition_on():
    """The default scenario has every addition off, whether written out or not (the node defaults
    are off too); improved.yaml is the same scenario with every addition on, plus the one
    companion setting (the filter's burn noise no longer covering the turn the allocator now
    predicts), and nothing else."""
    from starshade_gnc.config import ALLOCATOR_PARAMS, CONTROLLER_PARAMS, ESTIMATOR_PARAMS
    defaults = {s.name: s.default for s in (*ALLOCATOR_PARAMS, *CONTROLLER_PARAMS, *ESTIMATOR_PARAMS)}
    seeds, improved = load_scenario(), load_scenario(DEFAULT_SCENARIO.parent / 'improved.yaml')
    for node, key in ADDITIONS:
        assert defaults[key] is False, key
        assert seeds.params(node)[key] is False, (node, key)
        assert improved.params(node)[key] is True, (node, key)
    changed = {(node, key) for node in seeds.raw if node != 'dispersions' for key in seeds.params(node)
               if seeds.params(node)[key] != improved.params(node)[key]}
    assert changed == {*ADDITIONS, ('estimator', 'burn.attitude_hold_3sigma_deg')}
    assert seeds.dispersions() == improved.dispersions()


@pytest.mark.parametrize('edit,key', [
    (lambda d: d['estimator']['ros__parameters'].update(bogus=1) if 'estimator' in d else d.update(
        estimator={'ros__parameters': {'bogus': 1}}), 'estimator.bogus'),
    (lambda d: d['starshade_env']['ros__parameters']['formation'].update(distance_m='far'),
     'starshade_env.formation.distance_m'),
    (lambda d: d['/**']['ros__parameters']['mass'].update(dry_kg=-5.0), 'mass.dry_kg'),
    (lambda d: d['deadband_controller']['ros__parameters'].update(inner_threshold_m=0.95), 'deadband_controller.'),
    (lambda d: d.update(no_such_node={'ros__parameters': {}}), 'no_such_node'),
    (lambda d: d['/**']['ros__parameters'].update(nobody_declares_this=1.0), 'nobody_declares_this'),
    (lambda d: d['dispersions']['ros__parameters'].update(propellant_mass_3sigma_kg=-1.0),
     'dispersions.propellant_mass_3sigma_kg'),
    (lambda d: d['shear_sensor'].update(extra=1), 'shear_sensor'),
])
def test_bad_scenarios_name_the_key(edit, key):
    d = _default()
    edit(d)
    with pytest.raises(ScenarioError) as e:
        parse_scenario(d, 'test.yaml')
    assert key in str(e.value)
    assert str(e.value).startswith('test.yaml: ')


def test_cli_exit_code_2_before_any_process(tmp_path, capsys):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('starshade_env:\n  ros__parameters:\n    formation: {distance_m: [1, 2}\n')
    assert main(['--scenario', str(bad), '--out', str(tmp_path / 'o')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'not valid YAML' in err[0]
    assert main(['--scenario', str(tmp_path / 'missing.yaml'), '--out', str(tmp_path / 'o')]) == 2
    assert 'no such scenario file' in capsys.readouterr().err
    assert main(['--set', 'thrust_allocator.min_on_time_s=-1', '--out', str(tmp_path / 'o')]) == 2
    assert 'thrust_allocator.min_on_time_s' in capsys.readouterr().err
    assert not (tmp_path / 'o').exists()


def test_script_exit_code_is_2_for_a_wrong_type(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('range_sensor:\n  ros__parameters:\n    sigma_3_m: "five hundred"\n')
    r = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'run_formation.py'), '--scenario', str(bad),
                        '--out', str(tmp_path / 'o')], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert 'range_sensor.sigma_3_m' in r.stderr


def test_estimator_mass_is_the_scenarios_known_mass():
    """The estimator's Δv-scale prior divides the mass knowledge by the spacecraft's mass: it is
    the scenario's known mass (dry + propellant on board), not a fixed 1,300 kg, unless the
    scenario sets it."""
    for name in ('worst_case', 'habex'):
        path = DEFAULT_SCENARIO.parent / f'{name}.yaml'
        mass = yaml.safe_load(path.read_text())['/**']['ros__parameters']['mass']
        params = prepare_run(load_scenario(path), 1, 10.0).node_params
        assert params['estimator']['burn.nominal_mass_kg'] == mass['dry_kg'] + mass['propellant_kg']
    assert prepare_run(load_scenario(DEFAULT_SCENARIO.parent / 'habex.yaml'), 1, 10.0).node_params[
        'estimator']['burn.nominal_mass_kg'] == 6600.0
    explicit = load_scenario(None).with_params('estimator', **{'burn.nominal_mass_kg': 2000.0})
    assert prepare_run(explicit, 1, 10.0).node_params['estimator']['burn.nominal_mass_kg'] == 2000.0


def test_set_overrides_apply_together_then_validate_once():
    # Alone, outer 0.3 is below the default targeting radius 0.7 and is refused; with the radius
    # lowered by a later --set the whole is valid, whatever the order.
    sets = ['deadband_controller.inner_threshold_m=0.25', 'deadband_controller.outer_threshold_m=0.3',
            'deadband_controller.targeting_radius_m=0.25']
    for order in (sets, sets[::-1]):
        params = _apply_sets(load_scenario(), order).params('deadband_controller')
        assert (params['inner_threshold_m'], params['outer_threshold_m'], params['targeting_radius_m']) == (0.25, 0.3, 0.25)
    with pytest.raises(ScenarioError, match='targeting_radius_m'):
        _apply_sets(load_scenario(), sets[:2])


def test_exponent_floats_without_a_dot_are_numbers_in_sets_and_files(tmp_path):
    # PyYAML (YAML 1.1) reads `1e-18` as a string; a user writes it so (the ROS CLI and YAML 1.2
    # read it as a number), for a --set on the command line and in a scenario file alike.
    params = _apply_sets(load_scenario(), ['estimator.process.jerk_psd=3e-19']).params('estimator')
    assert params['process.jerk_psd'] == 3e-19 and isinstance(params['process.jerk_psd'], float)
    assert parse_override('estimator.process.jerk_psd=-2E+1') == ('estimator', 'process.jerk_psd', -20.0)
    doc = _default()
    doc.setdefault('estimator', {}).setdefault('ros__parameters', {})['process.jerk_psd'] = 'EXP'
    path = tmp_path / 'exp.yaml'
    path.write_text(yaml.safe_dump(doc).replace("EXP", '1e-17'))
    assert load_scenario(path).params('estimator')['process.jerk_psd'] == 1e-17
    # what stays a string: a number's look-alikes, which the parameter's type check then refuses
    with pytest.raises(ScenarioError, match='expected a number'):
        _apply_sets(load_scenario(), ['estimator.process.jerk_psd=1e'])
