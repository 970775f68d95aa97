"""Two runs at once on different ROS domains do not see each other; a third run on a domain that
already has a run's nodes refuses to start (exit 3)."""
import pytest
from reliability_helpers import Bag, ClockProbe, finish, run_pids, start_run, summary

pytestmark = pytest.mark.slow

DURATION = 150
REALTIME_DURATION = 120    # long enough for run c to start and be refused while the full suite loads the machine
PER_TICK = ['/clock', '/truth/relative', '/sensors/shear', '/sensors/range', '/sensors/attitude', '/gnc/estimate',
            '/gnc/delta_v_cmd', '/gnc/thruster_cmd']


def test_parallel_runs_are_isolated_and_a_busy_domain_is_refused(tmp_path):
    # a at 1 tick per wall second (--realtime): its graph is up all the time c tries to start,
    # at little CPU cost
    slow_ok = ('--set', 'starshade_env.lockstep.timeout_s=30')     # no timeout from a loaded machine
    a = start_run(tmp_path / 'a', REALTIME_DURATION, '--realtime', *slow_ok, seed=3)
    b = start_run(tmp_path / 'b', DURATION, *slow_ok, seed=4)
    da = a.domain
    assert da != b.domain
    with ClockProbe(da) as probe:
        try:
            probe.wait_tick(1, proc=a)             # a's nodes are up and its loop runs
            code_c, _, err_c = finish(start_run(tmp_path / 'c', DURATION, seed=5, domain=da))   # refused on purpose
            a_alive = a.poll() is None and probe.tick_s < REALTIME_DURATION - 1
        finally:
            results = [finish(a), finish(b)]
    assert a_alive, (a.poll(), probe.tick_s)
    assert code_c == 3, err_c[-2000:]
    assert f'ROS_DOMAIN_ID {da} already has nodes of a formation run' in err_c
    assert len(err_c.strip().splitlines()) == 1
    assert not (tmp_path / 'c' / 'bag').exists() and not run_pids(tmp_path / 'c')
    truths = []
    for (code, _, err), name, seed, n in zip(results, 'ab', (3, 4), (REALTIME_DURATION, DURATION)):
        assert code == 0, err[-3000:]
        bag = Bag(tmp_path / name / 'bag')
        for topic in PER_TICK:          # a graph that saw the other's messages would have twice as many
            assert bag.counts[topic] == n, (name, topic, bag.counts[topic])
        # the ready reports (the environment's own may precede the recorder's subscription) name
        # this graph's nodes once each per report period: nothing of the other graph
        ready = {d[1] for d in bag.diags if d[2] == 'ready'} - {'starshade_env'}
        assert ready == {'shear_sensor', 'range_sensor', 'attitude_sensor', 'estimator', 'deadband_controller', 'thrust_allocator', 'recorder'}
        assert not [d for d in bag.diags if d[2].startswith('lockstep timeout')]
        s = summary(tmp_path / name)
        assert s['seed'] == seed and s['requirement_met'] and s['ticks'] == n
        truths.append(bag.truth)
    assert truths[0][0].tolist() != truths[1][0].tolist()       # different seeds, different runs
