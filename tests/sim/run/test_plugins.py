"""The plugin pattern: a node's `plugin` parameter selects the core class; a second class that
satisfies the node's Protocol flies instead of the default, anything else is refused up front.

The run-time check is structural on method names (`typing.runtime_checkable`); the signatures are
checked by mypy against the Protocols."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from domains import run_on_a_free_domain

from starshade_env.environment import Environment
from starshade_gnc.allocator import ThrustAllocator
from starshade_gnc.deadband import DeadbandController
from starshade_gnc.estimator import Estimator
from starshade_msgs_py.interfaces import (
    AllocatorCore,
    AttitudeSensorCore,
    ControllerCore,
    EnvironmentCore,
    EstimatorCore,
    RangeSensorCore,
    ShearSensorCore,
)
from starshade_msgs_py.params import ParameterError
from starshade_msgs_py.plugins import load_plugin
from starshade_msgs_py.topics import NODE_ALLOCATOR, NODE_CONTROLLER, NODE_ESTIMATOR
from starshade_sensing.attitude import AttitudeSensor
from starshade_sensing.range import RangeSensor
from starshade_sensing.shear import ShearSensor
from starshade_sim.run.inprocess import run_inprocess
from starshade_sim.run.scenario import ScenarioError, load_scenario
from starshade_sim.run.setup import prepare_run

ROOT = Path(__file__).resolve().parents[3]
DURATION_S = 900.0   # long enough for the default controller to burn (seed 1 burns at ~50 s and ~370 s)


@pytest.mark.parametrize(('cls', 'protocol'), [
    (Estimator, EstimatorCore), (DeadbandController, ControllerCore), (ThrustAllocator, AllocatorCore),
    (ShearSensor, ShearSensorCore), (RangeSensor, RangeSensorCore), (AttitudeSensor, AttitudeSensorCore),
    (Environment, EnvironmentCore)])
def test_every_core_satisfies_its_protocol(cls, protocol):
    assert issubclass(cls, protocol)


def test_the_defaults_are_the_project_cores():
    scenario = load_scenario(None)
    assert load_plugin(NODE_ESTIMATOR, scenario.params(NODE_ESTIMATOR)['plugin']) is Estimator
    assert load_plugin(NODE_CONTROLLER, scenario.params(NODE_CONTROLLER)['plugin']) is DeadbandController
    assert load_plugin(NODE_ALLOCATOR, scenario.params(NODE_ALLOCATOR)['plugin']) is ThrustAllocator


@pytest.mark.parametrize(('path', 'problem'), [
    ('plugin_fixtures:NoStep', 'not a class satisfying ControllerCore'),
    ('plugin_fixtures:Missing', 'cannot be imported'),
    ('no_such_module:X', 'cannot be imported'),
    ('plugin_fixtures', 'expected module:Class'),
])
def test_a_class_that_is_not_a_controller_is_refused(path, problem):
    with pytest.raises(ParameterError, match=problem):
        load_plugin(NODE_CONTROLLER, path)
    with pytest.raises(ScenarioError, match=f'deadband_controller.plugin.*{problem}'):
        load_scenario(None).with_params(NODE_CONTROLLER, plugin=path)


def _run(scenario):
    return run_inprocess(prepare_run(scenario, 1, DURATION_S))


def test_a_second_controller_selected_by_the_parameter_flies():
    default = _run(load_scenario(None))
    assert default['burns'] >= 1          # the comparison below must be able to fail
    chosen = _run(load_scenario(None).with_params(NODE_CONTROLLER, plugin='plugin_fixtures:NeverBurn'))
    assert chosen['burns'] == 0 and chosen['thruster_burns'] == 0
    assert chosen['ticks'] == default['ticks'] == int(DURATION_S)
    assert chosen['max_lateral_m'] > default['max_lateral_m']     # nobody corrects the drift


@pytest.mark.slow
def test_the_node_shell_flies_the_selected_controller_over_dds(tmp_path):
    """The controller node builds its core from the parameter too: over DDS the same choice gives
    the same (burn-free) run as in-process, where the default controller burns at ~244 s."""
    helpers = str(ROOT / 'tests' / 'helpers')
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [helpers, os.environ.get('PYTHONPATH')])))
    choice = ['--set', 'deadband_controller.plugin=plugin_fixtures:NeverBurn']
    runs = {}
    how = dict(capture_output=True, text=True, timeout=300, env=env)
    for mode in ('dds', 'inp'):
        out = tmp_path / mode
        args = [sys.executable, str(ROOT / 'scripts' / 'run_formation.py'), '--no-progress', '--duration', '300',
                '--seed', '1', '--out', str(out), *choice]
        if mode == 'dds':
            proc = run_on_a_free_domain(lambda domain, args=args: subprocess.run([*args, '--domain-id', str(domain)], **how))
        else:
            proc = subprocess.run([*args, '--in-process'], **how)
        assert proc.returncode == 0, proc.stderr[-3000:]
        runs[mode] = json.loads((out / 'summary.json').read_text())
        assert 'plugin: plugin_fixtures:NeverBurn' in (out / 'params.yaml').read_text()
    assert runs['dds']['burns'] == runs['inp']['burns'] == 0
    assert runs['dds']['max_lateral_m'] == runs['inp']['max_lateral_m']
    assert _run(load_scenario(None))['burn_times_s'][0] < 300.0   # the default would have burned
