"""The plugin pattern: a node's `plugin` parameter selects the core class; a second class that
satisfies the node's Protocol flies instead of the default, anything else is refused up front.

The run-time check is structural on method names (`typing.runtime_checkable`); the signatures are
checked by mypy against the Protocols."""
from __future__ import annotations

import pytest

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
