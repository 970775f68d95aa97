"""Closed loop with the real cores: in-process, composed (every node in one process, one
executor) and through the orchestrator as separate processes; the graph runs give the bag,
statistics and truth trajectory of the in-process run."""
import json
import subprocess
import sys
from datetime import UTC, date, datetime
from pathlib import Path

import numpy as np
import pytest
from domains import DOMAIN_ATTEMPTS, free_domain, run_on_a_free_domain
from sim_helpers import bag_epoch_ns, read_bag, read_diagnostics, read_payloads, read_stamps

from starshade_msgs_py.topics import ALL_TOPICS
from starshade_sim.run.inprocess import run_inprocess
from starshade_sim.run.scenario import load_scenario
from starshade_sim.run.setup import prepare_run

ROOT = Path(__file__).resolve().parents[3]
PER_TICK = [t.name for t in ALL_TOPICS if t.name != '/diagnostics']


def test_inprocess_closed_loop_holds_the_disk_and_records_every_tick(tmp_path):
    duration = 1800
    setup = prepare_run(load_scenario(), seed=3, duration_s=duration)
    stats = run_inprocess(setup, tmp_path / 'bag')
    assert stats['max_lateral_m'] < 1.0
    assert stats['burns'] >= 1 and stats['burns'] == stats['thruster_burns']
    counts, truth = read_bag(tmp_path / 'bag')
    for topic in PER_TICK:
        assert counts[topic] == duration, topic
    # the statistics agree with an independent reading of the bag
    assert abs(np.hypot(truth[:, 1], truth[:, 2]).max() - stats['max_lateral_m']) < 1e-12


def _run(args, timeout=300):
    return subprocess.run([sys.executable, str(ROOT / 'scripts' / 'run_formation.py'), '--no-progress', *args],
                          capture_output=True, text=True, timeout=timeout)


def _run_on_a_free_domain(args):
    return run_on_a_free_domain(lambda domain: _run([*args, '--domain-id', str(domain)]))


# Live parameter sets mid-run (lockstep holds tick 150 until the controller acknowledged them).
SET_AT = ['--set-at', '150', 'deadband_controller.inner_threshold_m=0.3', '--set-at', '150',
          'deadband_controller.outer_threshold_m=0.4', '--set-at', '150', 'deadband_controller.targeting_radius_m=0.3',
          '--set-at', '200', 'range_sensor.sigma_3_m=300.0']


# Keys a graph run's summary adds to an in-process run's (process-per-node and composed alike).
GRAPH_ONLY_KEYS = {'startup_s', 'domain_id', 'peak_rss_total_mb', 'cpu_s_by_node', 'restarts', 'recording_gaps'}


def _assert_same_run(graph: Path, inp: Path, ticks: int) -> tuple[dict, dict]:
    """A graph run and an in-process run of one seed: same bag (per-topic counts, event
    diagnostics, truth trajectory bit for bit, every per-tick message byte for byte) and the same
    statistics; returns both summaries."""
    counts_g, truth_g = read_bag(graph / 'bag')
    counts_i, truth_i = read_bag(inp / 'bag')
    assert {t: counts_g[t] for t in PER_TICK} == {t: counts_i[t] for t in PER_TICK}
    # the graph adds only its start-up handshake and end-of-run reports to /diagnostics
    shell = ('ready', 'run complete')
    assert [d for d in read_diagnostics(graph / 'bag') if d[2] not in shell] == read_diagnostics(inp / 'bag')
    assert truth_g.shape == truth_i.shape == (ticks, 4)
    np.testing.assert_array_equal(truth_g, truth_i)
    # the nodes publish the bytes of starshade_msgs_py.cdr, which the in-process loop records
    payloads_g, payloads_i = read_payloads(graph / 'bag', PER_TICK), read_payloads(inp / 'bag', PER_TICK)
    for topic in PER_TICK:
        assert payloads_g[topic] == payloads_i[topic], topic
    sg = json.loads((graph / 'summary.json').read_text())
    si = json.loads((inp / 'summary.json').read_text())
    for key in ('max_lateral_m', 'burns', 'correction_burns', 'delta_v_total_mps', 'propellant_used_kg',
                'parameter_changes'):
        assert sg[key] == si[key], key
    assert set(sg) - set(si) == GRAPH_ONLY_KEYS
    return sg, si


@pytest.mark.slow
def test_dds_run_equals_inprocess_run(tmp_path):
    duration = '300'
    dds = _run_on_a_free_domain(['--duration', duration, '--seed', '9', '--out', str(tmp_path / 'dds'), *SET_AT])
    assert dds.returncode == 0, dds.stderr[-3000:]
    inp = _run(['--duration', duration, '--seed', '9', '--out', str(tmp_path / 'inp'), '--in-process', *SET_AT])
    assert inp.returncode == 0, inp.stderr[-3000:]
    sd, si = _assert_same_run(tmp_path / 'dds', tmp_path / 'inp', 300)
    assert [(c['t_s'], c['node']) for c in sd['parameter_changes']] == [(150.0, 'deadband_controller')] * 3 \
        + [(200.0, 'range_sensor')]
    assert sd['mode'] == 'dds' and si['mode'] == 'inprocess'
    # every node's CPU, the environment's and the recorder's too (they exit by themselves, before
    # the orchestrator's last look at /proc)
    assert len(sd['cpu_s_by_node']) == 8 and min(sd['cpu_s_by_node'].values()) > 0.0, sd['cpu_s_by_node']
    # `ros2 topic delay` style: /clock is ROS time on the scenario's UTC date (the summary's
    # epoch_utc plus the tick), and every header of a tick carries its /clock (the sensors'
    # time tags are their own)
    clock, stamps = read_stamps(tmp_path / 'dds' / 'bag')
    epoch_utc = datetime.strptime(sd['epoch_utc'], '%Y-%m-%dT%H:%M:%S.%fZ').replace(tzinfo=UTC)
    assert datetime.fromtimestamp(clock[0] / 1e9, UTC).date() == epoch_utc.date() == date(2026, 12, 31)
    assert abs(clock[0] - round(epoch_utc.timestamp() * 1e9)) < 1e6       # epoch_utc: ms resolution
    assert clock == [clock[0] + k * 10**9 for k in range(300)] and bag_epoch_ns(tmp_path / 'dds' / 'bag') == clock[0]
    for topic in ('/truth/telescope', '/truth/relative', '/truth/relative_accel', '/truth/attitude',
                  '/sensors/attitude', '/gnc/estimate', '/gnc/accel_estimate', '/gnc/delta_v_cmd'):
        assert sorted(stamps[topic]) == clock, topic


def test_composed_run_equals_inprocess_run(tmp_path):
    """Every node and the recorder in one process on one executor (--composed) fly the run of the
    in-process loop, a live parameter set included (its service call served by the same executor)."""
    flags = ['--duration', '120', '--seed', '9', '--set-at', '60', 'deadband_controller.targeting_radius_m=0.3']
    composed = _run_on_a_free_domain([*flags, '--out', str(tmp_path / 'composed'), '--composed'])
    assert composed.returncode == 0, composed.stderr[-3000:]
    inp = _run([*flags, '--out', str(tmp_path / 'inp'), '--in-process'])
    assert inp.returncode == 0, inp.stderr[-3000:]
    sc, _ = _assert_same_run(tmp_path / 'composed', tmp_path / 'inp', 120)
    assert [(c['t_s'], c['node']) for c in sc['parameter_changes']] == [(60.0, 'deadband_controller')]
    assert sc['mode'] == 'composed' and list(sc['cpu_s_by_node']) == ['composed'] and sc['restarts'] == {}
    assert (tmp_path / 'composed' / 'logs' / 'composed.log').is_file()


def test_a_node_that_raises_ends_a_composed_run(tmp_path):
    """One process has no crash restart: a callback that raises ends the run (not completed, the
    reason names it), with the bag closed and the statistics of the ticks that ran."""
    from starshade_sim.run.composed import ComposedRun
    from starshade_sim.run.graph import DomainBusy

    helpers = str(ROOT / 'tests' / 'helpers')
    sys.path.insert(0, helpers)
    try:
        scenario = load_scenario().with_params('deadband_controller', plugin='plugin_fixtures:RaisesAtStep20')
        setup = prepare_run(scenario, seed=4, duration_s=60)
        for attempt in range(DOMAIN_ATTEMPTS):
            run = ComposedRun(setup, tmp_path, tmp_path / 'bag', 'mcap', False, free_domain())
            try:
                stats, completed, interrupted = run.run()
                break
            except DomainBusy:      # someone came onto the domain after the probe: another one
                if attempt == DOMAIN_ATTEMPTS - 1:
                    raise
    finally:
        sys.path.remove(helpers)
    assert not completed and not interrupted
    assert 'RuntimeError in a node callback' in run.end_reason and 'no crash restart' in run.end_reason
    assert 'controller fault at step 20' in (tmp_path / 'logs' / 'composed.log').read_text()
    counts, _ = read_bag(tmp_path / 'bag')
    assert stats['ticks'] == counts['/clock'] and 20 <= stats['ticks'] < 60
