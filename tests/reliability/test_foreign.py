"""Participants from outside the graph: a run refuses (exit 3, one line naming what it found) a
domain on which anyone else publishes or subscribes a topic of the contract — a simulator's
/clock, a subscriber of a sensor topic — before it starts a single node. Another formation run on
the domain is refused the same way (test_isolation.py)."""
import time

import pytest
from domains import free_domain
from reliability_helpers import finish, run_pids, start_run, summary
from ros_helpers import ros_node

pytestmark = pytest.mark.slow
DURATION_MID_RUN = 40


def _refused(tmp_path, domain) -> str:
    code, _, err = finish(start_run(tmp_path, domain, 60))
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 3, err[-2000:]
    assert len(lines) == 1 and lines[0].startswith(f'error: ROS_DOMAIN_ID {domain} is in use: '), lines
    assert not run_pids(tmp_path) and not (tmp_path / 'bag').exists() and not list((tmp_path / 'logs').glob('*.log'))
    return lines[0]


def test_a_foreign_clock_makes_the_run_refuse_the_domain(tmp_path):
    from rosgraph_msgs.msg import Clock
    domain = free_domain()
    with ros_node('gazebo', domain) as (node, executor):
        pub = node.create_publisher(Clock, '/clock', 10)
        msg = Clock()
        node.create_timer(0.1, lambda: pub.publish(msg))      # a simulator's clock at 10 Hz
        run = start_run(tmp_path, domain, 60)
        while run.poll() is None:
            executor.spin_once(timeout_sec=0.05)
        code, _, err = finish(run)
    assert code == 3, err[-2000:]
    # the node's name follows its endpoints in discovery; on a loaded machine it may not be known yet
    assert f'error: ROS_DOMAIN_ID {domain} is in use: /clock is published by ' in err
    assert 'gazebo' in err or 'a participant without a node name' in err


def test_a_foreign_subscriber_of_a_sensor_topic_makes_the_run_refuse_the_domain(tmp_path):
    from geometry_msgs.msg import PoseWithCovarianceStamped
    domain = free_domain()
    with ros_node('listener', domain) as (node, executor):
        node.create_subscription(PoseWithCovarianceStamped, '/sensors/shear', lambda m: None, 10)
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        line = _refused(tmp_path, domain)
    assert line in (f'error: ROS_DOMAIN_ID {domain} is in use: /sensors/shear is subscribed by {who}; '
                    'use another --domain-id' for who in ('listener', 'a participant without a node name'))


def test_a_foreign_clock_joining_mid_run_changes_nothing(tmp_path):
    # It joins after the domain check; nobody can tell its messages by sender (the pip rclpy's
    # MessageInfo has no publisher GID), but only the environment's next tick is sim time: the run
    # equals the in-process run of its seed, and every foreign /clock is rejected and counted.
    import subprocess

    from reliability_helpers import Bag, ClockProbe, script
    from rosgraph_msgs.msg import Clock
    patient = ('--set', 'starshade_env.lockstep.timeout_s=30', '--set', 'estimator.input_timeout_s=30')
    domain = free_domain()
    with ClockProbe(domain) as probe:
        # paced at 1 tick per second, so the foreign clock is heard for most of the run
        run = start_run(tmp_path / 'dds', domain, DURATION_MID_RUN, '--realtime', *patient)
        probe.wait_tick(5, proc=run)
        with ros_node('gazebo', domain) as (node, executor):
            pub = node.create_publisher(Clock, '/clock', 10)
            stamps = iter([0, 10**6, 3, 0] * 10_000)
            sent = []

            def tick():
                msg = Clock()
                msg.clock.sec = next(stamps)
                pub.publish(msg)
                sent.append(msg.clock.sec)
            node.create_timer(0.1, tick)
            # Silent again well before the end (the run is paced at 1 tick/s; the probe's own
            # clock is no guide here, it hears the foreign one too): every foreign message
            # meets a running estimator and a running recorder.
            quiet_at = time.monotonic() + DURATION_MID_RUN - 15
            while run.poll() is None and time.monotonic() < quiet_at:
                executor.spin_once(timeout_sec=0.05)
        code, _, err = finish(run)
    assert code == 0, err[-2000:]
    twin = subprocess.run([*script('run_formation.py'), '--in-process', '--no-progress', '--duration',
                           str(DURATION_MID_RUN),
                           '--seed', '3', '--out', str(tmp_path / 'inprocess'), *patient],
                          capture_output=True, text=True, timeout=300)
    assert twin.returncode == 0, twin.stderr[-2000:]
    bag, ref = Bag(tmp_path / 'dds' / 'bag'), Bag(tmp_path / 'inprocess' / 'bag')
    foreign = bag.counts['/clock'] - DURATION_MID_RUN
    rejected = sum(n for key, n in summary(tmp_path / 'dds')['rejected_inputs'].items() if key.startswith('estimator: not'))
    # Each reader matches the foreign publisher at its own moment of discovery, so the recorder
    # and the estimator need not hear exactly the same foreign messages; every one the estimator
    # heard is rejected (none taken: the estimates below are the in-process ones).
    assert foreign > 0 and 0 < rejected <= len(sent), (foreign, rejected, len(sent))
    assert len(bag.estimates) == len(ref.estimates) == DURATION_MID_RUN
    assert all(t == u and (e == f).all() for (t, e), (u, f) in zip(bag.estimates, ref.estimates))
