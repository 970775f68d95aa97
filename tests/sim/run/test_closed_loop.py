"""Closed loop with the real cores: in-process, as rclpy nodes spun in this process, and through
the orchestrator as separate processes; DDS and in-process give the same truth trajectory."""
import json
import subprocess
import sys
from datetime import UTC, date, datetime
from pathlib import Path

import numpy as np
import pytest
from sim_helpers import bag_epoch_ns, read_bag, read_diagnostics, read_stamps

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


# Live parameter sets mid-run (lockstep holds tick 150 until the controller acknowledged them).
SET_AT = ['--set-at', '150', 'deadband_controller.inner_threshold_m=0.3', '--set-at', '150',
          'deadband_controller.outer_threshold_m=0.4', '--set-at', '150', 'deadband_controller.targeting_radius_m=0.3',
          '--set-at', '200', 'range_sensor.sigma_3_m=300.0']


@pytest.mark.slow
def test_dds_run_equals_inprocess_run(tmp_path, domain_id):
    duration = '300'
    dds = _run(['--duration', duration, '--seed', '9', '--out', str(tmp_path / 'dds'), '--domain-id', str(domain_id),
                *SET_AT])
    assert dds.returncode == 0, dds.stderr[-3000:]
    inp = _run(['--duration', duration, '--seed', '9', '--out', str(tmp_path / 'inp'), '--in-process', *SET_AT])
    assert inp.returncode == 0, inp.stderr[-3000:]
    counts_d, truth_d = read_bag(tmp_path / 'dds' / 'bag')
    counts_i, truth_i = read_bag(tmp_path / 'inp' / 'bag')
    assert {t: counts_d[t] for t in PER_TICK} == {t: counts_i[t] for t in PER_TICK}
    # the DDS graph adds only its start-up handshake and end-of-run reports to /diagnostics
    shell = ('ready', 'run complete')
    assert [d for d in read_diagnostics(tmp_path / 'dds' / 'bag') if d[2] not in shell] \
        == read_diagnostics(tmp_path / 'inp' / 'bag')
    assert truth_d.shape == truth_i.shape == (300, 4)
    np.testing.assert_array_equal(truth_d[:, 0], truth_i[:, 0])
    assert np.max(np.abs(truth_d[:, 1:] - truth_i[:, 1:])) <= 1e-9
    sd = json.loads((tmp_path / 'dds' / 'summary.json').read_text())
    si = json.loads((tmp_path / 'inp' / 'summary.json').read_text())
    for key in ('max_lateral_m', 'burns', 'correction_burns', 'delta_v_total_mps', 'propellant_used_kg',
                'parameter_changes'):
        assert sd[key] == si[key], key
    assert [(c['t_s'], c['node']) for c in sd['parameter_changes']] == [(150.0, 'deadband_controller')] * 3 \
        + [(200.0, 'range_sensor')]
    assert sd['mode'] == 'dds' and si['mode'] == 'inprocess'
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


def test_real_nodes_spun_in_one_process(tmp_path, domain_id, monkeypatch):
    """The node classes themselves, on one rclpy executor in this process, close the loop."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from starshade_env.node import EnvironmentNode
    from starshade_gnc.nodes import AllocatorNode, ControllerNode, EstimatorNode
    from starshade_sensing.nodes import AttitudeSensorNode, RangeSensorNode, ShearSensorNode
    from starshade_sim.run.graph import graph_params
    from starshade_sim.run.recorder import RecorderNode
    from starshade_sim.run.scenario import write_params_file

    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
    duration = 240
    setup = prepare_run(load_scenario(), seed=4, duration_s=duration)
    params_file = tmp_path / 'params.yaml'
    write_params_file(params_file, graph_params(setup, tmp_path / 'bag', 'mcap', tmp_path / 'stats.json'))
    rclpy.init(args=['--ros-args', '--params-file', str(params_file)])
    try:
        nodes = [cls() for cls in (EnvironmentNode, ShearSensorNode, RangeSensorNode, AttitudeSensorNode,
                                   EstimatorNode, ControllerNode, AllocatorNode, RecorderNode)]
        executor = SingleThreadedExecutor()
        for n in nodes:
            executor.add_node(n)
        env, recorder = nodes[0], nodes[-1]
        import time
        deadline = time.monotonic() + 120
        while not (env.finished and recorder.finished) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert env.finished and recorder.finished, 'the loop did not finish in 120 s'
        assert env.timeouts == 0
        for n in nodes:
            n.destroy_node()
    finally:
        rclpy.try_shutdown()
    stats = json.loads((tmp_path / 'stats.json').read_text())
    counts, truth = read_bag(tmp_path / 'bag')
    for topic in PER_TICK:
        assert counts[topic] == duration, topic
    assert np.hypot(truth[:, 1], truth[:, 2]).max() < 1.0
    assert stats['max_lateral_m'] < 1.0
