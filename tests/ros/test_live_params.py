"""Live parameters: the ROS-free checks (ParamSpec, the config cross-checks, read-only), and a DDS
run tuned through rclpy's parameter client, the SetParameters services `ros2 param set` uses: a
refused set answers successful=false with the reason and changes nothing; an accepted one is in
force from the next tick (it makes the controller burn at once) and is reported on /diagnostics
and in the bag."""
import subprocess
import sys
import time
from pathlib import Path

from domains import start_on_a_free_domain
from ros_helpers import ros_node
from sim_helpers import DEFAULT_EPOCH_NS, read_diagnostics

from starshade_gnc.config import CONTROLLER_PARAMS, ControllerConfig
from starshade_msgs_py.diagnostics import DiagMessage
from starshade_msgs_py.live import LiveParameters
from starshade_msgs_py.params import validate
from starshade_msgs_py.topics import NODE_CONTROLLER

ROOT = Path(__file__).resolve().parents[2]
DURATION = 400


def test_live_parameters_check_queue_and_apply():
    live = LiveParameters(NODE_CONTROLLER, CONTROLLER_PARAMS, validate(CONTROLLER_PARAMS, {}),
                          ControllerConfig.from_params)
    assert 'must be below outer_threshold_m' in live.propose({'inner_threshold_m': 0.95})
    assert 'read-only' in live.propose({'command_delay_s': 2.0})
    assert 'below the minimum' in live.propose({'targeting_radius_m': -1.0})
    assert live.apply(5_000_000_000) == (None, [])          # refusals queue nothing
    # alone, outer 0.3 < targeting radius 0.7 is refused; together with the radius it is fine
    assert live.propose({'outer_threshold_m': 0.3}) is not None
    assert live.propose({'inner_threshold_m': 0.2, 'outer_threshold_m': 0.3, 'targeting_radius_m': 0.2}) is None
    config, diags = live.apply(7_000_000_000)
    assert (config.inner_threshold_m, config.outer_threshold_m, config.targeting_radius_m) == (0.2, 0.3, 0.2)
    assert {d.values['key']: (d.values['old'], d.values['new'], d.values['tick']) for d in diags} == {
        'inner_threshold_m': ('0.7', '0.2', '7'), 'outer_threshold_m': ('0.9', '0.3', '7'),
        'targeting_radius_m': ('0.7', '0.2', '7')}
    assert all(d.message == DiagMessage.PARAMETER_SET and d.name == NODE_CONTROLLER for d in diags)


def test_parameter_client_against_a_dds_run(tmp_path):
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from rosgraph_msgs.msg import Clock

    # Not paced: the set lands at whatever tick the graph has reached; the in-process re-run
    # below schedules it at that same tick. A /clock reader joins once the run has checked its
    # domain (its first node started).
    run, domain = start_on_a_free_domain(lambda domain: subprocess.Popen(
        [sys.executable, str(ROOT / 'scripts' / 'run_formation.py'), '--no-progress', '--duration', str(DURATION),
         '--seed', '1', '--domain-id', str(domain), '--out', str(tmp_path / 'run')],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
    with ros_node('param_test', domain) as (node, executor):
        sim = {'t': -1}
        client = AsyncParameterClient(node, NODE_CONTROLLER)     # services only: not a contract topic
        node.create_subscription(Clock, '/clock', lambda m: sim.update(
            t=(m.clock.sec * 10**9 + m.clock.nanosec - DEFAULT_EPOCH_NS) // 10**9), 10)

        def call(future):
            deadline = time.monotonic() + 30
            while not future.done() and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
            assert future.done(), f'no answer from the parameter service (at sim tick {sim["t"]})'
            return future.result()

        # Discovered before the ticks start (the graph's start-up takes seconds): a request sent
        # to a service not yet matched is lost, and the unpaced 400-tick run may end before a
        # second try.
        assert client.wait_for_services(timeout_sec=120.0), 'the controller has no parameter services'
        deadline = time.monotonic() + 120
        while sim['t'] < 3 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert sim['t'] >= 3, 'the run did not start'
        refused = call(client.set_parameters([Parameter('inner_threshold_m', value=0.95)])).results[0]
        assert not refused.successful and 'must be below outer_threshold_m' in refused.reason
        for name, value in (('seed', 7), ('use_sim_time', False)):
            answer = call(client.set_parameters([Parameter(name, value=value)])).results[0]
            assert not answer.successful and 'read-only' in answer.reason.lower(), (name, answer.reason)
        got = call(client.get_parameters(['inner_threshold_m', 'seed'])).values
        assert (got[0].double_value, got[1].integer_value) == (0.7, 1)
        tight = [Parameter('inner_threshold_m', value=0.1), Parameter('outer_threshold_m', value=0.2),
                 Parameter('targeting_radius_m', value=0.1)]
        set_at = sim['t']
        assert call(client.set_parameters_atomically(tight)).result.successful
    out, err = run.communicate(timeout=120)
    assert run.returncode == 0, err[-2000:]
    diags = read_diagnostics(tmp_path / 'run' / 'bag')
    changes = [d for d in diags if d[2] == DiagMessage.PARAMETER_SET]
    assert sorted(dict(d[3])['key'] for d in changes) == ['inner_threshold_m', 'outer_threshold_m', 'targeting_radius_m']
    tick_ns = changes[0][0]
    assert set_at * 10**9 <= tick_ns < DURATION * 10**9     # the next tick the controller handled
    burns = [d[0] for d in diags if d[1] == NODE_CONTROLLER and d[2] == DiagMessage.BURN]
    # The same change scheduled in-process at that tick gives the same burns; without it, none.
    tick_s = str(tick_ns // 10**9)
    sets = [a for key, value in (('inner_threshold_m', 0.1), ('outer_threshold_m', 0.2), ('targeting_radius_m', 0.1))
            for a in ('--set-at', tick_s, f'{NODE_CONTROLLER}.{key}={value}')]
    for name, extra in (('scheduled', sets), ('untouched', [])):
        done = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'run_formation.py'), '--no-progress', '--in-process',
                               '--duration', str(DURATION), '--seed', '1', '--out', str(tmp_path / name), *extra],
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr[-2000:]
    burns_of = {name: [d[0] for d in read_diagnostics(tmp_path / name / 'bag')
                       if d[1] == NODE_CONTROLLER and d[2] == DiagMessage.BURN] for name in ('scheduled', 'untouched')}
    assert burns and burns == burns_of['scheduled'] and burns != burns_of['untouched']
    # before the change the run is the untouched one; from its tick on the burns differ
    assert [t for t in burns if t < tick_ns] == [t for t in burns_of['untouched'] if t < tick_ns]
