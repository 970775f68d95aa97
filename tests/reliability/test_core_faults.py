"""Bad inputs given straight to the cores (estimator, allocator, environment) and to the message
conversion: each is rejected with a diagnostic and leaves no trace in the state or the outputs."""
import math

import numpy as np
import pytest

from starshade_env.config import default_config
from starshade_env.environment import Environment
from starshade_gnc.allocator import ThrustAllocator
from starshade_gnc.config import ALLOCATOR_PARAMS, ESTIMATOR_PARAMS, AllocatorConfig, EstimatorConfig
from starshade_gnc.estimator import Estimator
from starshade_msgs_py.params import validate
from starshade_msgs_py.types import (
    N_THRUSTERS,
    NS_PER_S,
    Attitude,
    DeltaVCommand,
    Level,
    RangeMeasurement,
    ShearMeasurement,
    ThrusterCommand,
)
from starshade_ros import messages as ros
from starshade_sim.live import faults

D = 38.8e6
S = NS_PER_S


def _estimator() -> Estimator:
    return Estimator(EstimatorConfig.from_params(validate(ESTIMATOR_PARAMS, {})))


def _good(k: int, rng):
    tag = k * S - S // 2
    return (ShearMeasurement(tag, rng.normal(0.0, 0.05, 2), np.eye(2) * 0.1 ** 2),
            RangeMeasurement(tag + 1000, D + rng.normal(0.0, 150.0), (500.0 / 3) ** 2))


def _warm(n=40):
    rng = np.random.default_rng(1)
    est, twin = _estimator(), _estimator()
    for k in range(1, n):
        s, r = _good(k, rng)
        est.step(k * S, s, r, None)
        twin.step(k * S, s, r, None)
    return est, twin, rng


BAD_SHEAR = {
    'nan': (lambda k, s: ShearMeasurement(s.stamp_ns, np.array([math.nan, 0.0]), s.covariance), 'non-finite'),
    'inf': (lambda k, s: ShearMeasurement(s.stamp_ns, np.array([math.inf, 0.0]), s.covariance), 'non-finite'),
    'neg_inf': (lambda k, s: ShearMeasurement(s.stamp_ns, np.array([0.0, -math.inf]), s.covariance), 'non-finite'),
    'huge': (lambda k, s: ShearMeasurement(s.stamp_ns, np.array([1e30, 1e30]), s.covariance), 'absurd value'),
    'nan_cov': (lambda k, s: ShearMeasurement(s.stamp_ns, s.shear, np.full((2, 2), math.nan)), 'non-finite'),
    'negative_cov': (lambda k, s: ShearMeasurement(s.stamp_ns, s.shear, -np.eye(2)),
                     'covariance not positive definite'),
    'future': (lambda k, s: ShearMeasurement(k * S + int(1e6 * S), s.shear, s.covariance), 'time tag in the future'),
    'past': (lambda k, s: ShearMeasurement(0, s.shear, s.covariance), 'stale time tag'),
}
BAD_RANGE = {
    'nan': (lambda k, r: RangeMeasurement(r.stamp_ns, math.nan, r.variance), 'non-finite'),
    'inf': (lambda k, r: RangeMeasurement(r.stamp_ns, math.inf, r.variance), 'non-finite'),
    'neg_inf': (lambda k, r: RangeMeasurement(r.stamp_ns, -math.inf, r.variance), 'non-finite'),
    'huge': (lambda k, r: RangeMeasurement(r.stamp_ns, 1e30, r.variance), 'absurd value'),
    'negative': (lambda k, r: RangeMeasurement(r.stamp_ns, -D, r.variance), 'absurd value'),
    'future': (lambda k, r: RangeMeasurement(k * S + int(1e6 * S), r.range_m, r.variance), 'time tag in the future'),
    'past': (lambda k, r: RangeMeasurement(0, r.range_m, r.variance), 'stale time tag'),
}


def _same_estimate(a, b):
    np.testing.assert_array_equal(a.position, b.position)
    np.testing.assert_array_equal(a.velocity, b.velocity)
    np.testing.assert_array_equal(a.covariance, b.covariance)


@pytest.mark.parametrize('kind', sorted(BAD_SHEAR))
def test_estimator_rejects_bad_shear_and_is_untouched(kind):
    est, twin, rng = _warm()
    k = 40
    s, r = _good(k, rng)
    make, reason = BAD_SHEAR[kind]
    got, diags = est.step(k * S, make(k, s), r, None)
    ref, _ = twin.step(k * S, None, r, None)
    _same_estimate(got, ref)
    rejected = [d for d in diags if d.message.startswith('rejected /sensors/shear')]
    assert [d.values['reason'] for d in rejected] == [reason]
    assert rejected[0].level == Level.WARN and est.rejected['/sensors/shear'] == 1
    # and the next good sample is used normally
    s2, r2 = _good(k + 1, rng)
    a, da = est.step((k + 1) * S, s2, r2, None)
    b, _ = twin.step((k + 1) * S, s2, r2, None)
    _same_estimate(a, b)
    assert not [d for d in da if d.message.startswith('rejected')]


@pytest.mark.parametrize('kind', sorted(BAD_RANGE))
def test_estimator_rejects_bad_range_and_is_untouched(kind):
    est, twin, rng = _warm()
    k = 40
    s, r = _good(k, rng)
    make, reason = BAD_RANGE[kind]
    got, diags = est.step(k * S, s, make(k, r), None)
    ref, _ = twin.step(k * S, s, None, None)
    _same_estimate(got, ref)
    assert [d.values['reason'] for d in diags if d.message.startswith('rejected /sensors/range')] == [reason]


def test_estimator_rejects_duplicate_and_out_of_order_tags():
    est, twin, rng = _warm()
    k = 40
    s, r = _good(k, rng)
    est.step(k * S, s, r, None)
    twin.step(k * S, s, r, None)
    got, diags = est.step((k + 1) * S, s, r, None)              # the same messages again
    ref, _ = twin.step((k + 1) * S, None, None, None)
    _same_estimate(got, ref)
    reasons = sorted(d.values['reason'] for d in diags if d.message.startswith('rejected'))
    assert reasons == ['duplicate time tag', 'duplicate time tag']
    older = ShearMeasurement(s.stamp_ns - S // 10, s.shear, s.covariance)
    _, diags = est.step((k + 2) * S, older, None, None)
    assert [d.values['reason'] for d in diags if d.message.startswith('rejected')] == ['out-of-order time tag']


@pytest.mark.parametrize('dv,reason', [([math.nan, 0, 0], 'non-finite'), ([0, math.inf, 0], 'non-finite'),
                                       ([1e30, 0, 0], 'implausible')])
def test_estimator_rejects_bad_burn_command(dv, reason):
    est, twin, rng = _warm()
    k = 40
    s, r = _good(k, rng)
    got, diags = est.step(k * S, s, r, DeltaVCommand((k - 1) * S, np.array(dv, dtype=float)))
    ref, _ = twin.step(k * S, s, r, None)
    _same_estimate(got, ref)
    assert [d.values['reason'].split(' ')[0] for d in diags if d.message.startswith('rejected')] == [reason]
    assert np.isfinite(got.position).all() and np.isfinite(got.covariance).all()


def test_wrong_frame_fails_the_node_frame_check():
    good = faults.default_measurement('/sensors/shear', 5 * S, 0)
    assert ros.measurement_frame_ok(good)
    assert not ros.measurement_frame_ok(faults.measurement_fault('wrong_frame', '/sensors/shear', 5 * S, 0, good))


# ----------------------------------------------------------------------------- allocator

def _allocator():
    return ThrustAllocator(AllocatorConfig.from_params(validate(ALLOCATOR_PARAMS, {})))


ATT = Attitude(0, np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, 0.0, math.radians(2.0)]))


@pytest.mark.parametrize('dv,reason', [
    ([math.nan, 0.0, 0.0], 'non-finite'), ([0.0, math.inf, 0.0], 'non-finite'), ([0.0, 0.0, -math.inf], 'non-finite'),
    ([1e30, 0.0, 0.0], 'implausible |dv| 1e+30 m/s'), ([0.0, 0.0, 5.0], 'implausible |dv| 5 m/s')])
def test_allocator_rejects_bad_delta_v_and_fires_nothing(dv, reason):
    alloc = _allocator()
    before = alloc.propellant_used_kg
    cmd, diags = alloc.step(DeltaVCommand(10 * S, np.array(dv)), ATT)
    assert np.all(cmd.on_times == 0.0) and cmd.on_times.shape == (N_THRUSTERS,)
    assert [d.values['reason'] for d in diags] == [reason]
    assert diags[0].level == Level.ERROR and diags[0].message.startswith('rejected /gnc/delta_v_cmd')
    assert alloc.propellant_used_kg == before
    # a good command afterwards still allocates
    ok, diags = alloc.step(DeltaVCommand(11 * S, np.array([0.01, 0.0, 0.0])), ATT)
    assert ok.is_burn and np.isfinite(ok.on_times).all() and diags[0].message == 'allocation'


@pytest.mark.parametrize('quat', [[math.nan, 0, 0, 1.0], [0, 0, 0, 2.0], [0, 0, 0, 0.0]])
def test_allocator_rejects_bad_attitude(quat):
    cmd, diags = _allocator().step(DeltaVCommand(10 * S, np.array([0.01, 0, 0])),
                                   Attitude(0, np.array(quat, dtype=float), np.zeros(3)))
    assert not cmd.is_burn and diags[0].values['reason'] == 'invalid attitude'


# ----------------------------------------------------------------------------- environment

def _on_times(kind):
    t = np.zeros(N_THRUSTERS)
    if kind == 'wrong_length':
        return np.full(N_THRUSTERS - 3, 0.1)
    if kind == 'empty':
        return np.zeros(0)
    t[:4] = 0.2
    t[0] = {'nan': math.nan, 'inf': math.inf, 'negative': -0.5, 'huge': 1e30, 'above_max': 1e3}[kind]
    return t


@pytest.mark.parametrize('kind,reason', [
    ('nan', 'non-finite on-time'), ('inf', 'non-finite on-time'), ('negative', 'negative on-time'),
    ('huge', 'on-time above the maximum'), ('above_max', 'on-time above the maximum'),
    ('wrong_length', 'expected 16 on-times, got shape (13,)'), ('empty', 'expected 16 on-times, got shape (0,)')])
def test_environment_rejects_bad_thruster_command_and_fires_nothing(kind, reason):
    env = Environment(default_config(), np.random.default_rng(0))
    twin = Environment(default_config(), np.random.default_rng(0))
    for _ in range(5):
        env.step(None)
        twin.step(None)
    diags = env.step(ThrusterCommand(env.t_ns, _on_times(kind)))
    twin.step(None)
    assert len(diags) == 1 and diags[0].level == Level.ERROR
    assert diags[0].values['reason'].startswith(reason), diags[0].values['reason']
    for _ in range(5):          # nothing was scheduled either: the states stay identical
        assert not [d for d in env.step(None) if d.message == 'burn executed']
        twin.step(None)
    a, b = env.truth(), twin.truth()
    np.testing.assert_array_equal(a.relative.position, b.relative.position)
    np.testing.assert_array_equal(a.relative.velocity, b.relative.velocity)
    assert env.propellant_remaining_kg == twin.propellant_remaining_kg


def test_environment_rejects_command_of_another_tick():
    env = Environment(default_config(), np.random.default_rng(0))
    env.step(None)
    diags = env.step(ThrusterCommand(env.t_ns - S, np.full(N_THRUSTERS, 0.2)))
    assert 'is not the current tick' in diags[0].values['reason']


@pytest.mark.parametrize('kind', faults.THRUSTER_KINDS)
def test_rogue_thruster_messages_are_rejected_by_the_environment_check(kind):
    """The rogue messages the graph tests inject are exactly the ones the core rejects."""
    env = Environment(default_config(), np.random.default_rng(0))
    diags = env.step(ros.thruster_from_msg(faults.thruster_fault(kind), env.t_ns, 0))
    assert len(diags) == 1 and diags[0].message.startswith('rejected /gnc/thruster_cmd')
