"""Honest verdicts: a run that did not run every tick exits non-zero, says why in one line, and its
summary has `completed: false` and `requirement_met: false`, with the statistics of the ticks that
ran kept and labelled (`partial`), in-process and over DDS."""
import os
import signal
import time

import pytest
from reliability_helpers import ClockProbe, finish, script, start_run, summary, wait_pid

from starshade_sim.run.orchestrator import run_summary
from starshade_sim.run.scenario import load_scenario
from starshade_sim.run.setup import prepare_run


def _partial(s: dict, planned: int) -> None:
    assert s['completed'] is False and s['requirement_met'] is False and s['partial'] is True
    assert s['lateral_requirement_met'] is False and s['longitudinal_requirement_met'] is False
    assert s['ticks_planned'] == planned and s['end_reason']


def test_a_short_run_never_meets_the_requirement():
    # Statistics of 40 good ticks of a 60 s run: the verdict of those ticks is kept, labelled,
    # and the run's verdict is false whatever the caller claims about completion.
    scenario = load_scenario(None)
    setup = prepare_run(scenario, 1, 60)
    stats = {'ticks': 40, 'max_lateral_m': 0.1, 'requirement_met': True}
    s = run_summary(setup, stats, True, False, scenario, None)
    _partial(s, 60)
    assert s['requirement_met_in_ticks_run'] is True and s['ticks'] == 40
    done = run_summary(setup, {**stats, 'ticks': 60}, True, False, scenario, None)
    assert done['completed'] and done['requirement_met'] and 'partial' not in done


def test_interrupted_in_process_run_exits_130_with_partial_statistics(tmp_path):
    import subprocess
    run = subprocess.Popen([*script('run_formation.py'), '--in-process', '--no-bag', '--no-progress',
                            '--duration', '200000', '--out', str(tmp_path)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (tmp_path / 'params.yaml').is_file():     # the loop starts right after this file
        assert run.poll() is None and time.monotonic() < deadline, run.stderr.read() if run.stderr else ''
        time.sleep(0.05)
    time.sleep(2.0)
    run.send_signal(signal.SIGINT)
    code, _, err = finish(run)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 130, err
    assert len(lines) == 1 and lines[0].startswith('interrupted: nodes stopped, bag closed (interrupted by SIGINT'), err
    s = summary(tmp_path)
    _partial(s, 200000)
    assert s['interrupted'] and 0 <= s['ticks'] < 200000 and s['mode'] == 'inprocess'


@pytest.mark.slow
def test_a_graph_that_never_reaches_tick_0_fails(tmp_path):
    run = start_run(tmp_path, 60, '--set', 'starshade_env.wait_for_nodes=[no_such_node]',
                    '--set', 'starshade_env.lockstep.start_timeout_s=2')
    code, _, err = finish(run)
    assert code == 1, err
    assert 'error: run not completed: the graph did not reach tick 0: the environment exited with code 1' in err
    s = summary(tmp_path)
    _partial(s, 60)
    assert s['ticks'] == 0


@pytest.mark.slow
def test_a_stalled_graph_is_stopped_and_fails(tmp_path):
    # A frozen environment (SIGSTOP) publishes no tick and coasts none: only the orchestrator's
    # stall watch (3 lockstep timeouts + 30 s) can end the run.
    run = start_run(tmp_path, 600, '--set', 'starshade_env.lockstep.timeout_s=1')
    with ClockProbe(run.domain) as probe:
        probe.wait_tick(20, proc=run)
        os.kill(wait_pid(tmp_path, 'starshade_env'), signal.SIGSTOP)
        code, _, err = finish(run)
    assert code == 1, err
    assert 'error: run not completed: stalled at sim time' in err
    s = summary(tmp_path)
    _partial(s, 600)
    assert 20 <= s['ticks'] < 600
