"""kill -9 of node processes in the middle of a DDS run. Every node but the environment is
restarted by the orchestrator (the estimator from its last published estimate); the environment's
death ends the run with a clear error, and the bag is still closed and readable."""
import os
import signal
from pathlib import Path

import numpy as np
import pytest
from reliability_helpers import Bag, ClockProbe, finish, run_pids, start_run, summary, wait_pid

pytestmark = pytest.mark.slow

# deadband_controller is killed in its own test below (short run, 2 s lockstep timeout): until f5333ca its
# death deadlocked the loop.
KILLED = ['shear_sensor', 'range_sensor', 'attitude_sensor', 'estimator', 'thrust_allocator']
FIRST_KILL_S, KILL_SPACING_S = 40, 60
DURATION = 400
LOCKSTEP_TIMEOUT_S = 2.0
CONTROLLER_RUN_S = 100    # killed at 30: room for a slow restart (2 s per coasted tick)


@pytest.fixture(scope='module')
def crash_run(tmp_path_factory):
    """One run; each node killed in turn once the loop has resumed from the previous kill."""
    out = tmp_path_factory.mktemp('crashes')
    kills, transports = {}, {}
    run = start_run(out, DURATION, '--set', f'starshade_env.lockstep.timeout_s={LOCKSTEP_TIMEOUT_S}')
    with ClockProbe(run.domain) as probe:
        try:
            at = FIRST_KILL_S
            for node in KILLED:
                try:
                    probe.wait_tick(at, proc=run)
                except AssertionError as e:     # the loop did not resume after the previous kill
                    raise AssertionError(f'{e}; killed so far (sim s): {kills}') from None
                pid = wait_pid(out, node)
                transports[node] = _transport(pid)
                os.kill(pid, signal.SIGKILL)
                kills[node] = probe.tick_s
                wait_pid(out, node, not_pid=pid)             # the orchestrator started a new one
                at = max(at, kills[node]) + KILL_SPACING_S
        except BaseException:
            run.send_signal(signal.SIGINT)
            raise
        code, stdout, err = finish(run)
    return code, stdout, err, out, kills, Bag(out / 'bag'), transports


def _transport(pid: int) -> tuple[str | None, list[str]]:
    """A node process's FASTDDS_BUILTIN_TRANSPORTS and the Fast DDS shared-memory files it maps."""
    proc = Path(f'/proc/{pid}')
    environ = dict(kv.split('=', 1) for kv in (proc / 'environ').read_text().split('\0') if '=' in kv)
    maps = {ln.split()[-1] for ln in (proc / 'maps').read_text().splitlines() if '/dev/shm/fastrtps' in ln}
    return environ.get('FASTDDS_BUILTIN_TRANSPORTS'), sorted(maps)


def test_every_killed_node_is_restarted_and_the_run_ends_normally(crash_run):
    code, stdout, err, out, kills, bag, _ = crash_run
    assert code == 0, err[-3000:]
    s = summary(out)
    assert s['completed'] and not s['interrupted'] and s['ticks'] == DURATION and s['requirement_met']
    assert sorted(s['restarts']) == sorted(KILLED)
    # The restart is recorded at the sim time the orchestrator's own view shows when it sees the
    # death (its monitor may trail the graph by some ticks on a loaded machine): after the previous
    # kill and before the next one (the test waits for the new process).
    times = list(kills.values())
    for (node, _t), t_prev, t_next in zip(kills.items(), [0.0, *times[:-1]], [*times[1:], DURATION]):
        (r,) = s['restarts'][node]
        assert r['exit_code'] == -signal.SIGKILL
        assert t_prev <= r['sim_time_s'] <= t_next, (node, r, t_prev, t_next)
        assert f'warning: node {node} died (code -9)' in err
    assert bag.counts['/clock'] == DURATION
    assert not run_pids(out)


def test_the_killed_nodes_used_no_shared_memory_transport(crash_run):
    """Fast DDS's shared-memory transport is off in a process-per-node run (graph.node_transport):
    a killed node leaves no shared-memory port behind for the others to block on."""
    *_, transports = crash_run
    assert transports == {node: ('UDPv4', []) for node in KILLED}


def test_the_gaps_are_in_the_bag_and_the_summary(crash_run):
    code, stdout, err, out, kills, bag, _ = crash_run
    timeouts = [d[0] // 10**9 for d in bag.messages('starshade_env', 'lockstep timeout')]
    s = summary(out)
    assert len([f for f in s['faults'] if 'lockstep timeout' in f]) == len(timeouts)
    gaps = {}
    for node, t in kills.items():
        near = [k for k in timeouts if t - 2 <= k <= t + 10]
        gaps[node] = near
    # a killed sensor only costs its own samples (the estimator waits input_timeout_s, then goes on);
    # every other node's death loses the tick's command: the environment coasts 1–3 ticks
    # (up to 5 allowed: a restart on a loaded machine can take a few lockstep timeouts of 2 s)
    for node in ('shear_sensor', 'range_sensor'):
        topic = '/sensors/shear' if node == 'shear_sensor' else '/sensors/range'
        assert not gaps[node], (node, gaps[node])
        missing = [d for d in bag.messages('estimator', f'no {topic} message') if abs(d[0] / 1e9 - kills[node]) <= 10]
        assert 1 <= len(missing) <= 10, (node, len(missing))
    for node in ('attitude_sensor', 'estimator', 'thrust_allocator'):
        assert 1 <= len(gaps[node]) <= 5, (node, gaps[node], timeouts)
    assert len(timeouts) == sum(len(g) for g in gaps.values())      # no timeout away from a kill
    est_missing = bag.missing_ticks('/gnc/estimate', DURATION)
    assert est_missing and all(kills['estimator'] - 2 <= k <= kills['estimator'] + 10 for k in est_missing)
    print('lockstep timeouts per kill (tick s):', gaps, 'estimates missing at', est_missing)


def test_the_bag_has_every_sample_the_estimator_used_after_a_sensor_restart(crash_run):
    code, stdout, err, out, kills, bag, _ = crash_run
    for topic in ('/sensors/shear', '/sensors/range'):
        not_received = len(bag.messages('estimator', f'no {topic} message this tick'))
        assert bag.counts[topic] >= DURATION - not_received, (topic, bag.counts[topic], not_received)


def test_estimator_resumes_from_its_last_estimate(crash_run):
    code, stdout, err, out, kills, bag, _ = crash_run
    t_kill = kills['estimator']
    before = [(t, e) for t, e in bag.estimates if t / 1e9 <= t_kill]
    after = [(t, e) for t, e in bag.estimates if t / 1e9 > t_kill + 0.5]
    missing = bag.missing_ticks('/gnc/estimate', DURATION)
    after = [(t, e) for t, e in after if t / 1e9 > max(missing)]
    assert before and after
    t0, e0 = before[-1]
    t1, e1 = after[0]
    truth0, truth1 = bag.truth[t0], bag.truth[t1]
    err_before = np.hypot(*(e0[:2] - truth0[:2]))
    err_after = [np.hypot(*(e[:2] - bag.truth[t][:2])) for t, e in after[:5]]
    # a fresh estimator would start at its prior (lateral error ~ the dispersion, tenths of a metre;
    # longitudinal error ~ the 20 km range dispersion)
    assert max(err_after) < max(3 * err_before, 0.05), (err_before, err_after)
    assert abs(e1[2] - truth1[2]) < 2000.0, e1[2] - truth1[2]
    print(f'estimator gap {(t1 - t0) / 1e9:.0f} s; lateral error before {err_before:.4f} m, '
          f'after {[round(x, 4) for x in err_after]}')


def test_controller_death_costs_only_a_few_ticks(background):
    code, err, bag = background.result('controller_death', _controller_death_body)
    assert code == 0, err[-3000:]
    # the controller's restart (a few seconds) costs 1-5 lockstep timeouts of 2 s; the estimator
    # goes on without its command ('no /gnc/delta_v_cmd message this tick') and the loop resumes
    # How many ticks coast depends on how long the restart takes on this machine (printed, not
    # bounded); what must hold: one gap, from the kill on, with every missing estimate inside it,
    # commands again after it, and every timeout inside it or at its first tick after (the restarted
    # controller's first command, published for that tick, can reach the environment after the
    # 2 s timeout on a loaded machine: measured at load 38).
    timeouts = [d[0] // 10**9 for d in bag.messages('starshade_env', 'lockstep timeout')]
    missing = bag.missing_ticks('/gnc/estimate', CONTROLLER_RUN_S)
    no_cmd = bag.missing_ticks('/gnc/delta_v_cmd', CONTROLLER_RUN_S)
    assert timeouts and no_cmd, (timeouts, no_cmd)
    assert no_cmd == list(range(no_cmd[0], no_cmd[-1] + 1)) and no_cmd[0] >= 30, no_cmd
    assert no_cmd[-1] < CONTROLLER_RUN_S - 1, f'no command after the kill: {no_cmd}'
    assert set(missing) <= set(no_cmd), (missing, no_cmd)
    assert set(timeouts) <= set(range(no_cmd[0], no_cmd[-1] + 2)), (timeouts, no_cmd)
    assert bag.messages('estimator', 'no /gnc/delta_v_cmd message this tick')
    print(f'controller killed at tick {no_cmd[0]}: {len(no_cmd)} ticks without a command, '
          f'{len(timeouts)} lockstep timeouts, {len(missing)} estimates missing')


def _controller_death_body(out):
    run = start_run(out, CONTROLLER_RUN_S, '--set', 'starshade_env.lockstep.timeout_s=2')
    with ClockProbe(run.domain) as probe:
        try:
            probe.wait_tick(30, proc=run)
            pid = wait_pid(out, 'deadband_controller')
            os.kill(pid, signal.SIGKILL)
            wait_pid(out, 'deadband_controller', not_pid=pid)
        except BaseException:
            run.send_signal(signal.SIGINT)
            raise
        code, stdout, err = finish(run)
    return code, err, Bag(out / 'bag')


BACKGROUND_RUNS = {'controller_death': _controller_death_body}


def test_environment_death_stops_the_run_with_a_readable_bag(tmp_path):
    run = start_run(tmp_path, 600)
    with ClockProbe(run.domain) as probe:
        probe.wait_tick(50, proc=run)
        os.kill(wait_pid(tmp_path, 'starshade_env'), signal.SIGKILL)
        code, stdout, err = finish(run)
    assert code == 1
    assert 'error: run not completed: the environment exited with code -9 at sim time' in err
    s = summary(tmp_path)
    assert s['partial'] and not s['requirement_met'] and 50 <= s['ticks'] < 600
    assert not run_pids(tmp_path)
    assert (tmp_path / 'bag' / 'metadata.yaml').is_file()
    bag = Bag(tmp_path / 'bag')
    assert 50 <= bag.counts['/clock'] < 600
    assert bag.clock == [k * 10**9 for k in range(len(bag.clock))]
    s = summary(tmp_path)
    assert not s['completed'] and not s.get('restarts')
