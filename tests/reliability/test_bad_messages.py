"""Rogue publishers in a running DDS graph (scripts/inject_fault.py, as a user would run it):
bad measurements on /sensors/shear and /sensors/range, bad commands on /gnc/delta_v_cmd and
/gnc/thruster_cmd. Everything is judged from the bag and the exit code."""
import json
import math
import os
import signal
import subprocess
from collections import Counter

import numpy as np
import pytest
from reliability_helpers import Bag, ClockProbe, all_finite, finish, script, start_run, summary

from starshade_sim.live.faults import MEASUREMENT_REASON
from starshade_sim.run.orchestrator import EXIT_INTERRUPTED

pytestmark = pytest.mark.slow

MEAS_KINDS = ['nan', 'inf', 'neg_inf', 'huge', 'wrong_frame', 'future', 'past', 'duplicate']
PER_KIND = 2
MEAS_DURATION = 300
# The rogue messages go out at random ticks (gaps 1..11 ticks) drawn from this seed, printed by the
# tests; STARSHADE_FAULT_SEED=N replays another draw.
FAULT_SEED = int(os.environ.get('STARSHADE_FAULT_SEED', '20261215'))
# Waits long enough that no real input ever misses its tick on a loaded machine: the run must then
# equal the in-process run of its seed message for message, rogue messages or not.
PATIENT = ('--set', 'starshade_env.lockstep.timeout_s=30', '--set', 'estimator.input_timeout_s=30')
FUTURE_DV_TICK = 25
FUTURE_DV_FOLLOW = 25       # ticks the loop must run on after the future-stamped Δv
FUTURE_DV_RUN_S = 3600      # never reached: the test stops the run
# The graph hears inject_fault.py only when the run opts in (any other publisher is foreign).
INJECTABLE = ('--set', '/**.accept_fault_injector=true')


def _inject(domain, topic, kinds, start, count=1, every=3, seed=None):
    """Start an injector before its run: it waits for the environment, so it is on the graph long
    before the run's first ticks, and a run as short as 50 ticks cannot end before it joins. (Until
    the environment exists it has no endpoint on the contract's topics: the run's domain check
    passes.)"""
    extra = ['--seed', str(seed)] if seed is not None else []
    return subprocess.Popen([*script('inject_fault.py'), '--topic', topic, '--kind', ','.join(kinds),
                             '--count', str(count), '--every', str(every), '--start-tick', str(start),
                             '--domain-id', str(domain), *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _sent(proc):
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-2000:]
    return [json.loads(line) for line in out.splitlines() if line.startswith('{')]


def _measurement_body(out):
    run = start_run(out / 'dds', MEAS_DURATION, *PATIENT, *INJECTABLE, joining=lambda domain: [
        _inject(domain, '/sensors/shear', MEAS_KINDS, 30, PER_KIND, every=6, seed=FAULT_SEED),
        _inject(domain, '/sensors/range', MEAS_KINDS, 100, PER_KIND, every=6, seed=FAULT_SEED + 1)])
    shear, range_ = run.joining
    sent = {'/sensors/shear': _sent(shear), '/sensors/range': _sent(range_)}
    code, _, err = finish(run)
    twin = subprocess.run([*script('run_formation.py'), '--in-process', '--no-progress', '--duration',
                           str(MEAS_DURATION), '--seed', '3', '--out', str(out / 'inprocess'), *PATIENT],
                          capture_output=True, text=True, timeout=300)
    assert twin.returncode == 0, twin.stderr[-2000:]
    return code, err, out / 'dds', sent, Bag(out / 'dds' / 'bag'), Bag(out / 'inprocess' / 'bag')


@pytest.fixture(scope='module')
def measurement_run(background):
    return background.result('bad_measurements', _measurement_body)


def test_every_bad_measurement_is_rejected_with_its_reason(measurement_run):
    code, err, out, sent, bag, _ = measurement_run
    assert code == 0, err[-3000:]
    for topic, msgs in sent.items():
        print(f'{topic}: rogue messages at ticks {[m["tick_s"] for m in msgs]} (seed {FAULT_SEED})')
        assert len(msgs) == PER_KIND * len(MEAS_KINDS)
        rejected = bag.rejected('estimator', topic)
        expected = Counter(MEASUREMENT_REASON[m['kind']] for m in msgs if m['kind'] != 'duplicate')
        # The copy of a real sample is a duplicate of its tag, or out of order when a newer real
        # sample was processed first; no real sample is rejected for any reason.
        dups = sum(m['kind'] == 'duplicate' for m in msgs)
        expected['duplicate time tag'] = rejected['duplicate time tag']
        expected['out-of-order time tag'] = dups - rejected['duplicate time tag']
        assert +rejected == +expected, (topic, dict(rejected), dict(expected))
        # every rogue message is in the bag besides the one real message per tick
        assert bag.counts[topic] == MEAS_DURATION + len(msgs)


def test_rogue_measurements_cost_no_real_sample(measurement_run):
    # Bug 7 (docs/reliability.md): a rogue message completed the estimator's tick before the real
    # sample arrived, which then lagged one tick, self-sustaining, and was rejected as 'older than
    # filter time'. A run with rogue messages at random ticks equals the in-process run of its seed
    # without any, estimate for estimate: no real sample is lost or used at another tick.
    code, err, out, sent, bag, twin = measurement_run
    assert code == 0, err[-3000:]
    s = summary(out)
    assert s['requirement_met'] and s['completed'] and s['ticks'] == MEAS_DURATION
    assert not s['faults'] and not [d for d in bag.diags if d[2].startswith('lockstep timeout')]
    assert not [d for d in bag.diags if d[2].startswith('no /sensors/')]
    assert len(bag.estimates) == len(twin.estimates) == MEAS_DURATION
    differing = [t / 1e9 for (t, e), (u, f) in zip(bag.estimates, twin.estimates) if t != u or not np.array_equal(e, f)]
    assert not differing, f'estimates differ from the run without rogue messages at {differing[:10]} s'
    assert len(bag.delta_v) == len(twin.delta_v)
    assert all(t == u and np.array_equal(a, b) for (t, a), (u, b) in zip(bag.delta_v, twin.delta_v))


def test_no_nan_or_inf_reaches_the_commands(measurement_run):
    _, _, _, _, bag, _ = measurement_run
    assert len(bag.delta_v) == 300 and len(bag.thruster) == 300
    assert all_finite(v for _, v in bag.delta_v) and all_finite(bag.thruster)
    assert all_finite(e for _, e in bag.estimates)
    for _t, _name, _msg, values in bag.messages('starshade_env', 'burn executed'):
        assert all(math.isfinite(float(values[k])) for k in ('delta_v_x_mps', 'delta_v_y_mps', 'delta_v_z_mps'))


# ----------------------------------------------------------------------------- bad commands

DV_KINDS = ['nan', 'inf', 'huge']
THR_KINDS = ['nan', 'inf', 'negative', 'huge', 'wrong_length']
ENV_REASON = {'nan': 'non-finite on-time', 'inf': 'non-finite on-time', 'negative': 'negative on-time',
              'huge': 'on-time above the maximum', 'wrong_length': 'expected 16 on-times, got shape (13,)'}
DURATION = 250


def _command_body(out):
    run = start_run(out, DURATION, *INJECTABLE, joining=lambda domain: [     # seed 3: first burn at tick 91
        _inject(domain, '/gnc/delta_v_cmd', DV_KINDS, 20), _inject(domain, '/gnc/thruster_cmd', THR_KINDS, 40)])
    dv, thr = run.joining
    sent = {'dv': _sent(dv), 'thr': _sent(thr)}
    code, _, err = finish(run)
    return code, err, out, sent, Bag(out / 'bag')


@pytest.fixture(scope='module')
def command_run(background):
    return background.result('bad_commands', _command_body)


def test_environment_rejects_every_bad_thruster_command(command_run):
    code, err, out, sent, bag = command_run
    assert code == 0, err[-3000:]
    reasons = [d[3]['reason'] for d in bag.messages('starshade_env', 'rejected /gnc/thruster_cmd')]
    assert len(reasons) == len(THR_KINDS) == len(sent['thr'])
    for kind in THR_KINDS:
        want = ENV_REASON[kind]
        assert sum(r.startswith(want) for r in reasons) == sum(ENV_REASON[k] == want for k in THR_KINDS), reasons


def test_bad_delta_v_is_rejected_or_dropped_and_nothing_unsafe_fires(command_run):
    code, err, out, sent, bag = command_run
    alloc = bag.rejected('thrust_allocator', '/gnc/delta_v_cmd')
    # A rogue Δv stamped with the current tick either wins the pairing with that tick's attitude
    # (rejected, zero on-times published) or is dropped unpaired; never allocated.
    assert sum(alloc.values()) <= len(DV_KINDS)
    assert set(alloc) <= {'non-finite', 'implausible |dv| 1.73e+30 m/s'}
    assert all(math.isfinite(float(d[3]['burn_duration_s'])) and math.isfinite(float(d[3]['propellant_kg']))
               for d in bag.messages('thrust_allocator', 'allocation'))
    # Only the injected non-finite thruster messages are non-finite in the bag: the allocator
    # itself never published one.
    bad = [t for t in bag.thruster if not np.isfinite(t).all()]
    assert len(bad) == sum(k in ('nan', 'inf') for k in THR_KINDS)
    for _, _, _, v in bag.messages('starshade_env', 'burn executed'):
        dv = np.array([float(v[k]) for k in ('delta_v_x_mps', 'delta_v_y_mps', 'delta_v_z_mps')])
        assert np.isfinite(dv).all() and np.linalg.norm(dv) < 0.1
        assert 0.0 < float(v['propellant_kg']) < 0.1
    s = summary(out)
    assert s['requirement_met'] and s['ticks'] == DURATION
    assert all(math.isfinite(x) for x in (s['delta_v_total_mps'], s['propellant_used_kg']))


def test_rogue_thruster_command_does_not_shift_the_lockstep(command_run):
    _, _, _, _, bag = command_run
    commanded = [d[0] for d in bag.messages('deadband_controller', 'burn')]
    executed = [float(d[3]['start_s']) for d in bag.messages('starshade_env', 'burn executed')]
    assert commanded and len(executed) == len(commanded)
    lag = [e - c / 1e9 for c, e in zip(commanded, executed)]
    # nominal: thrust starts one command delay (1 s, 3σ 0.05 s) after the command's tick
    assert all(abs(x - 1.0) < 0.1 for x in lag), lag


def test_rogue_thruster_command_does_not_blind_the_estimator(command_run):
    _, _, _, _, bag = command_run
    future = sum(bag.rejected('estimator', t)['time tag in the future'] for t in ('/sensors/shear', '/sensors/range'))
    assert future == 0, f'{future} real samples rejected as "time tag in the future"'


def test_future_stamped_delta_v_does_not_stall_the_loop(background):
    """A Δv command stamped for a future tick, injected into a running graph: the loop goes on at
    every tick for `FUTURE_DV_FOLLOW` ticks after it without a lockstep timeout (the bug: the
    environment took it as that future tick's command and the loop stalled). The run is long and
    stopped by the test once it has gone on that far, so an injector that joins late on a loaded
    machine still meets a running loop."""
    code, err, sent, bag = background.result('future_delta_v', _future_dv_body)
    assert code == EXIT_INTERRUPTED, err[-3000:]
    rogue_tick = int(sent[0]['tick_s'])
    assert [m['kind'] for m in sent] == ['future'] and rogue_tick >= FUTURE_DV_TICK
    assert bag.missing_ticks('/gnc/estimate', rogue_tick + FUTURE_DV_FOLLOW) == []
    assert not bag.messages('starshade_env', 'lockstep timeout')


def _future_dv_body(out):
    # 30 s: a loaded machine never times out; a stalled loop (the bug) shows as timeouts, or as
    # sim time that does not reach the ticks after the rogue command
    run = start_run(out, FUTURE_DV_RUN_S, '--set', 'starshade_env.lockstep.timeout_s=30', *INJECTABLE,
                    joining=lambda domain: [_inject(domain, '/gnc/delta_v_cmd', ['future'], FUTURE_DV_TICK)])
    (rogue,) = run.joining
    with ClockProbe(run.domain) as probe:
        try:
            sent = _sent(rogue)
            probe.wait_tick(int(sent[0]['tick_s']) + FUTURE_DV_FOLLOW, proc=run)
        finally:
            run.send_signal(signal.SIGINT)
        code, _, err = finish(run)
    return code, err, sent, Bag(out / 'bag')


BACKGROUND_RUNS = {'bad_measurements': _measurement_body, 'bad_commands': _command_body,
                   'future_delta_v': _future_dv_body}
