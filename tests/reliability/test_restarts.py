"""What a restarted estimator is given: the last published estimate and the burn command that
estimate does not include yet. Without that burn the restarted filter misses the Δv for good (a
lateral error growing as Δv·t, the flake of test_crashes.py::test_estimator_resumes_from_its_last_estimate
when the kill fell within two ticks of a burn command)."""
from types import SimpleNamespace

import numpy as np

from starshade_gnc.config import ESTIMATOR_PARAMS, EstimatorConfig
from starshade_gnc.estimator import Estimator
from starshade_msgs_py.decode import published_estimate
from starshade_msgs_py.params import validate
from starshade_msgs_py.types import NS_PER_S, DeltaVCommand
from starshade_sim.run.graph import GraphRun, node_transport, restore_params

DV = np.array([2e-3, -1e-3, 0.0])      # a typical deadband burn (m/s)
EPOCH_NS = 1_798_761_530_816_000_000    # the default scenario's epoch in ROS time (not a whole second)


def _command_msg(stamp_ns: int, dv) -> SimpleNamespace:
    ros_ns = EPOCH_NS + stamp_ns       # on the wire: ROS time
    stamp = SimpleNamespace(sec=ros_ns // NS_PER_S, nanosec=ros_ns % NS_PER_S)
    return SimpleNamespace(header=SimpleNamespace(stamp=stamp), vector=SimpleNamespace(x=dv[0], y=dv[1], z=dv[2]))


def _monitor_with(commands: dict[int, np.ndarray]) -> GraphRun:
    g = GraphRun.__new__(GraphRun)          # only the monitor's command memory is exercised
    g.epoch_ns = EPOCH_NS
    g._commands = {t: _command_msg(t, dv) for t, dv in commands.items()}
    return g


def test_the_burn_an_estimate_does_not_include_is_handed_on():
    t0 = 200 * NS_PER_S
    estimate = SimpleNamespace(stamp_ns=t0)
    zero = np.zeros(3)
    # commanded at the estimate's tick or the one before: not in the estimate yet
    for c in (t0, t0 - NS_PER_S):
        burn = _monitor_with({c - NS_PER_S: zero, c: DV, c + NS_PER_S: zero})._unapplied_burn(estimate)
        assert burn is not None and burn.stamp_ns == c and np.array_equal(burn.delta_v, DV)
    # two ticks before: the estimate includes it
    assert _monitor_with({t0 - 2 * NS_PER_S: DV, t0 - NS_PER_S: zero, t0: zero})._unapplied_burn(estimate) is None


def test_a_restored_estimator_given_the_pending_burn_matches_the_one_that_lived():
    cfg = EstimatorConfig.from_params(validate(ESTIMATOR_PARAMS, {}))
    lived = Estimator(cfg)
    for k in range(0, 201):
        e, _ = lived.step(k * NS_PER_S, None, None, None)
    t0 = 200 * NS_PER_S
    saved = published_estimate(e)
    burn = DeltaVCommand(t0, DV)            # commanded on the estimate of t0; the estimator died then
    params = restore_params(saved, burn)
    assert params['restore.burn_stamp_ns'] == t0 and params['restore.burn_delta_v_mps'] == DV.tolist()
    outcomes = {}
    for given in (True, False):
        fresh = Estimator(cfg)
        fresh.restore(saved)
        r = None
        for k in range(201, 261):
            r, _ = fresh.step(k * NS_PER_S, None, None, burn if (given and k == 205) else None)
        outcomes[given] = r
    for k in range(201, 261):
        e, _ = lived.step(k * NS_PER_S, None, None, burn if k == 201 else None)
    # the one that lived applied k·Δv with k at its prior 1, exactly what the restored one does
    assert np.allclose(outcomes[True].velocity, e.velocity, atol=1e-9), (outcomes[True].velocity, e.velocity)
    assert np.linalg.norm(outcomes[False].velocity - e.velocity) > 0.9 * np.linalg.norm(DV)


def test_only_the_environments_next_tick_is_sim_time():
    from starshade_msgs_py.stamps import TickSequence
    ticks = TickSequence()
    assert ticks.problem(0) is None and ticks.problem(NS_PER_S) is None
    # a simulator's clock on the domain: its own times, repeats, fractions, jumps
    for foreign in (0, NS_PER_S, NS_PER_S + 1, 10**6 * NS_PER_S, 5 * NS_PER_S):
        assert ticks.problem(foreign) is not None
    assert ticks.last_ns == NS_PER_S and ticks.problem(2 * NS_PER_S) is None
    restarted = TickSequence(after_ns=200 * NS_PER_S)
    assert restarted.problem(150 * NS_PER_S) == 'not after the restored tick'
    assert restarted.problem(207 * NS_PER_S) is None and restarted.problem(208 * NS_PER_S) is None


def test_restartable_nodes_use_no_shared_memory_unless_the_user_chose_a_transport():
    assert node_transport({'ROS_DOMAIN_ID': '5'}) == {'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}
    for key, value in (('FASTDDS_BUILTIN_TRANSPORTS', 'SHM'), ('FASTRTPS_DEFAULT_PROFILES_FILE', '/etc/dds.xml'),
                       ('FASTDDS_DEFAULT_PROFILES_FILE', '/etc/dds.xml')):
        assert node_transport({key: value}) == {}, key
