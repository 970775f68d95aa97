"""Heartbeat diagnostics and /rosout: the node status summary (diagnostic_updater style) from the
vocabulary's NodeHealth, and a live graph where every node sends heartbeats at 1 Hz of wall clock
and logs its burns through its ROS logger to /rosout."""
import subprocess
import sys
import time
from pathlib import Path

from domains import start_on_a_free_domain
from ros_helpers import ros_node

from starshade_msgs_py.diagnostics import HEARTBEAT_KEY, NodeHealth, is_heartbeat, rejection
from starshade_msgs_py.topics import (
    NODE_ALLOCATOR,
    NODE_ATTITUDE,
    NODE_CONTROLLER,
    NODE_ENV,
    NODE_ESTIMATOR,
    NODE_RANGE,
    NODE_RECORDER,
    NODE_SHEAR,
)
from starshade_msgs_py.types import Diagnostic, Level

ROOT = Path(__file__).resolve().parents[2]
NODES = {NODE_ENV, NODE_SHEAR, NODE_RANGE, NODE_ATTITUDE, NODE_ESTIMATOR, NODE_CONTROLLER, NODE_ALLOCATOR, NODE_RECORDER}


def test_node_health_levels_counts_and_change_of_level():
    h = NodeHealth('estimator')
    h.tick(1_000_000_000)
    first = h.heartbeat()
    assert first.level == Level.OK and first.message == 'running' and is_heartbeat(first.values)
    assert first.values['ticks_handled'] == '1' and first.values['last_burn_s'] == 'none'
    # a rejection raises the level: the node must report at once; the burn is remembered
    warn = Diagnostic(2_000_000_000, Level.WARN, 'estimator', rejection('/sensors/shear', 'nan'), {})
    assert h.events([Diagnostic(2_000_000_000, Level.OK, 'estimator', 'burn', {})]) is False
    assert h.events([warn]) is True
    second = h.heartbeat()
    assert second.level == Level.WARN and second.values['rejections_total'] == '1'
    assert second.values['last_burn_s'] == '2.000' and second.values[HEARTBEAT_KEY] == '2'
    # nothing since: back to OK, which differs from the last published level
    assert h.events([]) is True
    assert h.heartbeat().level == Level.OK
    assert not is_heartbeat(warn.values)


def test_live_graph_heartbeats_and_rosout(tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from rcl_interfaces.msg import Log
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    # Thresholds far inside the initial dispersion: the controller burns within the first ticks.
    tight = ['--set', 'deadband_controller.inner_threshold_m=0.001', '--set', 'deadband_controller.outer_threshold_m=0.002',
             '--set', 'deadband_controller.targeting_radius_m=0.001']
    # Nodes send heartbeats from construction on, through the start-up handshake; the run
    # burns at ~55 s of sim time. It is stopped once every node has beaten twice: its length only
    # has to outlast that (a 120-tick run could end, and its recorder exit, within one heartbeat
    # period of the recorder's start).
    # /diagnostics is a topic of the contract: its reader joins once the run has checked that
    # nobody else uses its domain's topics (before any node of the graph exists).
    run, domain = start_on_a_free_domain(lambda domain: subprocess.Popen(
        [sys.executable, str(ROOT / 'scripts' / 'run_formation.py'), '--no-progress', '--duration', '3600',
         '--domain-id', str(domain), '--out', str(tmp_path / 'run'), *tight],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
    with ros_node('heartbeat_test', domain) as (node, executor):
        beats, logs = {}, []

        def on_diag(msg):
            for s in msg.status:
                if any(kv.key == HEARTBEAT_KEY for kv in s.values):
                    beats.setdefault(s.name, []).append(time.monotonic())
        rosout_qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)
        node.create_subscription(Log, '/rosout', logs.append, rosout_qos)
        node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 1000)
        try:
            deadline = time.monotonic() + 90
            while time.monotonic() < deadline and not (
                    all(len(beats.get(n, ())) >= 2 for n in NODES)
                    and any(m.name == NODE_CONTROLLER and m.msg.startswith('burn') for m in logs)):
                executor.spin_once(timeout_sec=0.1)
        finally:
            run.terminate()
            run.wait(timeout=60)
    assert set(beats) >= NODES, sorted(beats)
    burns = [m for m in logs if m.name == NODE_CONTROLLER and m.msg.startswith('burn')]
    assert burns and burns[0].level == Log.INFO, [(m.name, m.msg) for m in logs][:20]
