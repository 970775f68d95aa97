"""Participants from outside the graph: a run refuses (exit 3, one line naming what it found) a
domain on which anyone else publishes or subscribes a topic of the contract — a simulator's
/clock, a subscriber of a sensor topic — before it starts a single node. Another formation run on
the domain is refused the same way (test_isolation.py). One that joins during the run is not
heard: every node takes a topic's messages only from the publisher the graph assigns to it."""
import time

import pytest
from domains import free_domain
from reliability_helpers import finish, run_pids, start_run, summary
from ros_helpers import ros_node

pytestmark = pytest.mark.slow
DURATION_MID_RUN = 40


def _refused(tmp_path, domain) -> str:
    code, _, err = finish(start_run(tmp_path, 60, domain=domain))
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
        run = start_run(tmp_path, 60, domain=domain)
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


def test_a_foreign_publisher_joining_mid_run_changes_nothing(tmp_path):
    # It joins after the domain check and publishes well-formed messages a node would take: on
    # every real /clock the exact next tick, on every real shear and range sample a copy tagged
    # one second later (the next sample's time tag) and moved (0.3 m of shear, 1 km of range),
    # repeated at 20 Hz. Every node takes a topic's messages only from the publisher the graph
    # assigns to it (by publisher GID): the run, its bag and its truth equal the in-process run
    # of its seed, and every foreign message is rejected, reported and counted.
    import subprocess

    from geometry_msgs.msg import PoseWithCovarianceStamped
    from reliability_helpers import Bag, ClockProbe, script
    from rosgraph_msgs.msg import Clock

    from starshade_msgs_py.publishers import FOREIGN_PUBLISHER, UNNAMED
    from starshade_ros.messages import is_no_sample
    from starshade_ros.node import RELIABLE
    patient = ('--set', 'starshade_env.lockstep.timeout_s=30', '--set', 'estimator.input_timeout_s=30')
    moves = {'/sensors/shear': ('x', 0.3), '/sensors/range': ('z', 1000.0)}
    # paced at 1 tick per second, so the foreign node is heard for most of the run
    run = start_run(tmp_path / 'dds', DURATION_MID_RUN, '--realtime', *patient)
    domain = run.domain
    with ClockProbe(domain) as probe:
        probe.wait_tick(5, proc=run)
        with ros_node('gazebo', domain) as (node, executor):
            clock_pub = node.create_publisher(Clock, '/clock', RELIABLE)
            pubs = {t: node.create_publisher(PoseWithCovarianceStamped, t, RELIABLE) for t in moves}
            ours, latest, sent = set(), {}, []

            def signature(m):
                p = m.pose.pose.position
                return m.header.stamp.sec, m.header.stamp.nanosec, p.x, p.y, p.z

            def publish(topic, msg):
                pubs[topic].publish(msg)
                sent.append(topic)

            def on_clock(m):
                if (m.clock.sec, m.clock.nanosec) in ours:
                    return
                fake = Clock()
                fake.clock.sec, fake.clock.nanosec = m.clock.sec + 1, m.clock.nanosec
                ours.add((fake.clock.sec, fake.clock.nanosec))
                clock_pub.publish(fake)
                sent.append('/clock')

            def on_sample(topic):
                axis, offset = moves[topic]

                def spoof(m):
                    if signature(m) in ours or is_no_sample(m):
                        return
                    m.header.stamp.sec += 1
                    setattr(m.pose.pose.position, axis, getattr(m.pose.pose.position, axis) + offset)
                    ours.add(signature(m))
                    latest[topic] = m
                    publish(topic, m)
                return spoof
            node.create_subscription(Clock, '/clock', on_clock, RELIABLE)
            for t in moves:
                node.create_subscription(PoseWithCovarianceStamped, t, on_sample(t), RELIABLE)
            node.create_timer(0.05, lambda: [publish(t, m) for t, m in list(latest.items())])
            # the fault injector is foreign too for a run that did not opt in, and says so
            injector = subprocess.Popen([*script('inject_fault.py'), '--topic', '/sensors/shear', '--kind', 'nan',
                                         '--domain-id', str(domain), '--wait', '20'],
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            # Silent again well before the end (the run is paced at 1 tick/s; the probe's own
            # clock is no guide here, it hears the foreign one too): every foreign message
            # meets running nodes, and their last reports are out before the bag closes.
            quiet_at = time.monotonic() + DURATION_MID_RUN - 15
            while run.poll() is None and time.monotonic() < quiet_at:
                executor.spin_once(timeout_sec=0.02)
        code, _, err = finish(run)
    assert code == 0, err[-2000:]
    injected, refusal = injector.communicate(timeout=60)
    assert injector.returncode == 1 and not injected.strip(), (injector.returncode, injected, refusal)
    assert refusal.strip() == (f'error: the run on ROS domain {domain} rejects the fault injector as a foreign '
                               'publisher: start it with --set /**.accept_fault_injector=true'), refusal
    twin = subprocess.run([*script('run_formation.py'), '--in-process', '--no-progress', '--duration',
                           str(DURATION_MID_RUN),
                           '--seed', '3', '--out', str(tmp_path / 'inprocess'), *patient],
                          capture_output=True, text=True, timeout=300)
    assert twin.returncode == 0, twin.stderr[-2000:]
    bag, ref = Bag(tmp_path / 'dds' / 'bag'), Bag(tmp_path / 'inprocess' / 'bag')
    assert {'/clock', '/sensors/shear', '/sensors/range'} <= set(sent), sorted(set(sent))
    # nothing foreign in the bag (the recorder rejects them too), the truth and the estimates
    # are the clean run's
    for topic in ('/clock', *moves):
        assert bag.counts[topic] == ref.counts[topic], (topic, bag.counts[topic], ref.counts[topic])
    assert sorted(bag.truth) == sorted(ref.truth) and all((bag.truth[t] == ref.truth[t]).all() for t in ref.truth)
    assert len(bag.estimates) == len(ref.estimates) == DURATION_MID_RUN
    assert all(t == u and (e == f).all() for (t, e), (u, f) in zip(bag.estimates, ref.estimates))
    # rejected for what they are, reported rate-limited, and counted in the summary
    rejected = summary(tmp_path / 'dds')['rejected_inputs']
    reports = [d for d in bag.diags if d[3].get('reason') == FOREIGN_PUBLISHER]
    for name in ('estimator', 'recorder'):
        mine = [d[3] for d in reports if d[1] == name]
        assert 0 < rejected.get(f'{name}: {FOREIGN_PUBLISHER}', 0) == sum(int(v['count']) for v in mine) \
            <= len(sent), (name, rejected, len(sent))
        assert 5 * len(mine) < sum(int(v['count']) for v in mine), len(mine)      # a flood, not a report each
        assert all(v['publisher'] in ('gazebo', UNNAMED) and len(v['gid']) == 32 for v in mine)
    assert {v['topic'] for d in reports if d[1] == 'estimator' for v in [d[3]]} == {'/clock', *moves}
    assert not [k for k in rejected if k.startswith('estimator: not')], rejected   # no clock got that far
