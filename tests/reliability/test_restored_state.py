"""A restarted controller resumes its Δv calibration and a restarted estimator its Δv scale and
covariance, from what the graph last published (their `state` events on /diagnostics, and the
controller's last burn): one DDS run with both switches on, the controller killed after its first
calibration and the estimator after the second burn's, compared with the uninterrupted
(in-process) run of the same seed."""
import json
import os
import signal

import numpy as np
import pytest
from reliability_helpers import Bag, ClockProbe, finish, start_run, summary, wait_pid

from starshade_sim.run.inprocess import run_inprocess
from starshade_sim.run.scenario import load_scenario
from starshade_sim.run.setup import prepare_run

pytestmark = pytest.mark.slow

SEED = 3
DURATION = 1600
SWITCHES = {('deadband_controller', 'calibration.enabled'): True, ('estimator', 'estimate_delta_v_scale'): True}
# Seed 3's timeline (the in-process run): burns at 148 and 979 s, calibrations at 449 and 1280 s.
KILL_CONTROLLER_S = 520      # after the first calibration: dv_scale 1.0067, nothing pending
KILL_ESTIMATOR_S = 1360      # after the second calibration: k learnt from two burns (≈ 2.9σ from its prior)


def _states(bag: Bag, node: str) -> dict[int, dict]:
    return {t: v for t, name, message, v in bag.diags if name == node and message == 'state'}


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp('restored')
    scenario = load_scenario(None).with_overrides([(n, k, v) for (n, k), v in SWITCHES.items()])
    run_inprocess(prepare_run(scenario, SEED, DURATION), out / 'reference')
    sets = [a for (n, k), v in SWITCHES.items() for a in ('--set', f'{n}.{k}={str(v).lower()}')]
    kills = {}
    run = start_run(out / 'dds', DURATION, *sets, '--set', 'starshade_env.lockstep.timeout_s=2', seed=SEED)
    with ClockProbe(run.domain) as probe:
        try:
            for node, at in (('deadband_controller', KILL_CONTROLLER_S), ('estimator', KILL_ESTIMATOR_S)):
                probe.wait_tick(at, proc=run)
                pid = wait_pid(out / 'dds', node)
                os.kill(pid, signal.SIGKILL)
                kills[node] = int(probe.tick_s)
                wait_pid(out / 'dds', node, not_pid=pid)
        except BaseException:
            run.send_signal(signal.SIGINT)
            raise
        code, _, err = finish(run)
    assert code == 0, err[-3000:]
    return out, kills, Bag(out / 'reference'), Bag(out / 'dds' / 'bag')


def test_both_were_restarted_mid_run(runs):
    out, kills, _, _ = runs
    s = summary(out / 'dds')
    assert sorted(s['restarts']) == ['deadband_controller', 'estimator'] and s['completed']
    # far enough from the events that the test reads: the calibration at 449 s and the burn at 979 s
    assert 449 < kills['deadband_controller'] < 979 - 30 and 1280 < kills['estimator'] < DURATION - 120, kills


def test_the_restarted_controller_resumes_its_calibration(runs):
    _, kills, ref, dds = runs
    # Until the estimator's kill the estimates are the uninterrupted run's (the controller's own
    # dead ticks had no burn due), so the restored controller must decide exactly as the one that
    # lived: the same burn with the same dv_scale, the same calibration to the last digit.
    # A fresh controller would burn with dv_scale 1 and calibrate from there.
    window = range(kills['deadband_controller'] * 10**9, kills['estimator'] * 10**9)
    ref_states = {t: v for t, v in _states(ref, 'deadband_controller').items() if t in window}
    assert sorted(ref_states) == [979 * 10**9, 1280 * 10**9]
    assert {t: v for t, v in _states(dds, 'deadband_controller').items() if t in window} == ref_states
    burns = [(t, v['dv_scale']) for t, name, message, v in dds.diags
             if name == 'deadband_controller' and message == 'burn' and t in window]
    assert burns == [(979 * 10**9, '1.00668')]


def test_the_restarted_estimator_resumes_its_delta_v_scale_and_covariance(runs):
    _, kills, ref, dds = runs
    after = {t: v for t, v in _states(dds, 'estimator').items() if t > kills['estimator'] * 10**9}
    reference = _states(ref, 'estimator')
    assert len(after) >= 2
    for t, v in after.items():
        x, P = np.array(json.loads(v['x'])), np.array(json.loads(v['covariance'])).reshape(10, 10)
        x_ref = np.array(json.loads(reference[t]['x']))
        P_ref = np.array(json.loads(reference[t]['covariance'])).reshape(10, 10)
        sigma_k = np.sqrt(P_ref[9, 9])
        # The scale is restored from the last state event (≤ 60 s before the kill): what the
        # lived filter learnt since then is lost, and the measurements after the restart pull
        # the two together again. Bound: the filter's own 1σ of k (a fresh filter, k = 1 at its
        # prior, is ≈ 2.9σ off here, so the bound tells the two apart).
        assert abs(x[9] - x_ref[9]) <= sigma_k, (t, x[9], x_ref[9], sigma_k)
        assert abs(1.0 - x_ref[9]) > 2 * sigma_k
        # Covariance: the restored one, propagated with the same measurements, converges to the
        # lived one. Bound: each standard deviation within 20 % and each correlation within 0.2
        # of the lived filter's (a filter restarted with uncorrelated blocks starts with
        # correlation 0 between position and velocity, where the lived one has ≈ 0.9).
        sd, sd_ref = np.sqrt(np.diag(P)), np.sqrt(np.diag(P_ref))
        assert np.all(np.abs(sd / sd_ref - 1.0) <= 0.2), (t, sd / sd_ref)
        corr, corr_ref = P / np.outer(sd, sd), P_ref / np.outer(sd_ref, sd_ref)
        assert np.max(np.abs(corr - corr_ref)) <= 0.2, (t, np.max(np.abs(corr - corr_ref)))
        print(f'estimator killed at {kills["estimator"]} s; at {t / 1e9:.0f} s: k {x[9]:.5f} vs {x_ref[9]:.5f} '
              f'(σk {sigma_k:.5f}), σ ratios {np.min(sd / sd_ref):.3f}..{np.max(sd / sd_ref):.3f}, '
              f'max correlation difference {np.max(np.abs(corr - corr_ref)):.3f}')
