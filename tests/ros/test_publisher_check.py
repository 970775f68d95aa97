"""Every input of a graph node takes messages only from the publisher the contract assigns to its
topic, told by the publisher's GID: the check itself (plain Python), and a node of the graph on
DDS under both rclpy executors the graph uses (EventsExecutor in every node process and the
composed run; SingleThreadedExecutor in tools), for a deserialized and a raw (recorder) input."""
import time

import pytest
from domains import free_domain

from starshade_msgs_py.publishers import (
    HOLD_LIMIT_S,
    NODE_NAME_UNKNOWN,
    UNNAMED,
    CheckedInput,
    ForeignReports,
    PublisherCheck,
)
from starshade_msgs_py.topics import NODE_SHEAR, publishers_of

LEGIT, FOREIGN, RESTARTED, NAMELESS = b'L' * 16, b'F' * 16, b'R' * 16, b'N' * 16


class _Graph:
    """What get_publishers_info_by_topic would say, and how often it was asked."""

    def __init__(self, endpoints):
        self.endpoints = dict(endpoints)
        self.lookups = 0

    def __call__(self):
        self.lookups += 1
        return list(self.endpoints.items())


def _input(graph, clock):
    got, foreign, held = [], [], []
    check = PublisherCheck('/sensors/shear', publishers_of('/sensors/shear'), graph)
    return CheckedInput(check, got.append, lambda *a: foreign.append(a), lambda: held.append(1), clock), got, foreign


def test_only_the_assigned_publisher_is_accepted_and_the_graph_is_asked_once_per_publisher():
    assert publishers_of('/sensors/shear') == (NODE_SHEAR,)
    graph = _Graph({LEGIT: NODE_SHEAR, FOREIGN: 'gazebo'})
    checked, got, foreign = _input(graph, lambda: 0.0)
    for i in range(50):
        checked.receive(('real', i), LEGIT)
        checked.receive(('fake', i), FOREIGN)
    assert got == [('real', i) for i in range(50)]
    assert foreign == [('/sensors/shear', FOREIGN, 'gazebo')] * 50
    assert graph.lookups == 1       # both verdicts cached from the first lookup


def test_a_restarted_publisher_is_looked_up_again_and_accepted():
    graph = _Graph({LEGIT: NODE_SHEAR})
    checked, got, foreign = _input(graph, lambda: 0.0)
    checked.receive(1, LEGIT)
    del graph.endpoints[LEGIT]
    graph.endpoints[RESTARTED] = NODE_SHEAR      # a new process: a new GID, the same node name
    checked.receive(2, RESTARTED)
    assert got == [1, 2] and not foreign and graph.lookups == 2


def test_a_publisher_not_yet_named_is_held_in_order_without_holding_up_the_others():
    now = [0.0]
    graph = _Graph({LEGIT: NODE_SHEAR, RESTARTED: NODE_NAME_UNKNOWN})
    checked, got, foreign = _input(graph, lambda: now[0])
    checked.receive('r1', RESTARTED)
    checked.receive('l1', LEGIT)               # a known publisher is not held up
    now[0] = 0.001
    checked.receive('r2', RESTARTED)
    assert got == ['l1'] and checked.release(now[0])
    graph.endpoints[RESTARTED] = NODE_SHEAR     # its participant's node list arrived
    now[0] = 0.1
    assert not checked.release(now[0])
    checked.receive('r3', RESTARTED)
    assert got == ['l1', 'r1', 'r2', 'r3'] and not foreign


def test_a_publisher_that_never_names_itself_is_rejected_after_the_hold_limit_and_asked_for_rarely():
    now = [0.0]
    graph = _Graph({NAMELESS: NODE_NAME_UNKNOWN})
    checked, got, foreign = _input(graph, lambda: now[0])
    for i in range(100):                         # a flood within one lookup period
        checked.receive(i, NAMELESS)
    assert graph.lookups == 1 and checked.release(HOLD_LIMIT_S / 2)
    assert not checked.release(HOLD_LIMIT_S + 1.0)
    assert not got and foreign == [('/sensors/shear', NAMELESS, UNNAMED)] * 100


def test_foreign_reports_are_rate_limited_and_count_every_rejection():
    reports = ForeignReports(1.0)
    published = []
    t = 0.0
    for _ in range(1000):                        # 1000 rejections over 5 s
        r = reports.rejected('/clock', FOREIGN, 'gazebo', t)
        if r is not None:
            published.append(r)
        published += reports.due(t)
        t += 0.005
    published += reports.due(t + 1.0)
    assert 5 <= len(published) <= 7
    assert published[0] == ('/clock', FOREIGN, 'gazebo', 1)
    assert sum(r[3] for r in published) == 1000
    assert all(r[:3] == ('/clock', FOREIGN, 'gazebo') for r in published)


# ----------------------------------------------------------------------------- on DDS

@pytest.fixture(params=['events', 'single_threaded'])
def executor_kind(request):
    return request.param


def test_a_graph_node_takes_only_its_publishers_messages_on_dds(executor_kind):
    rclpy = pytest.importorskip('rclpy')
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    from rclpy.serialization import deserialize_message

    from starshade_msgs_py.publishers import FOREIGN_PUBLISHER
    from starshade_msgs_py.topics import NODE_ESTIMATOR
    from starshade_ros.node import RELIABLE, GraphNode

    class Listener(GraphNode):
        defer_inputs = False

        def __init__(self, context):
            super().__init__(NODE_ESTIMATOR, (), context=context)
            self.got, self.raw = [], []
            self.sub('/sensors/shear', lambda m: self.got.append(m.pose.pose.position.x))
            self.sub('/sensors/shear', lambda b: self.raw.append(
                deserialize_message(b, PoseWithCovarianceStamped).pose.pose.position.x), raw=True)

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=free_domain())
    nodes = []
    try:
        listener = Listener(ctx)
        sensor = rclpy.create_node(NODE_SHEAR, context=ctx, enable_rosout=False, start_parameter_services=False)
        spoofer = rclpy.create_node('gazebo', context=ctx, enable_rosout=False, start_parameter_services=False)
        monitor = rclpy.create_node('monitor', context=ctx, enable_rosout=False, start_parameter_services=False)
        nodes = [listener, sensor, spoofer, monitor]
        diags = []
        monitor.create_subscription(DiagnosticArray, '/diagnostics', diags.append, RELIABLE)
        executor = EventsExecutor(context=ctx) if executor_kind == 'events' else SingleThreadedExecutor(context=ctx)
        for n in nodes:
            executor.add_node(n)
        real, fake = sensor.create_publisher(PoseWithCovarianceStamped, '/sensors/shear', RELIABLE), \
            spoofer.create_publisher(PoseWithCovarianceStamped, '/sensors/shear', RELIABLE)

        def spin_until(done, timeout=20.0):
            deadline = time.monotonic() + timeout
            while not done() and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.02)
            return done()
        assert spin_until(lambda: real.get_subscription_count() >= 2 and fake.get_subscription_count() >= 2)
        n = 40
        for i in range(n):
            msg = PoseWithCovarianceStamped()
            msg.pose.pose.position.x = float(i)
            real.publish(msg)
            msg.pose.pose.position.x = 1000.0 + i      # well-formed, interleaved with the real ones
            fake.publish(msg)

        def rejections():
            return [dict((kv.key, kv.value) for kv in s.values) for a in diags for s in a.status
                    if s.message == f'rejected /sensors/shear: {FOREIGN_PUBLISHER}']
        # two inputs reject n each; the first of each is reported at once, the rest summed
        # into the next report a period later (heartbeat, 1 s)
        assert spin_until(lambda: sum(int(r['count']) for r in rejections()) >= 2 * n), rejections()
        assert listener.got == listener.raw == [float(i) for i in range(n)]
        reports = rejections()
        assert sum(int(r['count']) for r in reports) == 2 * n and len(reports) <= 6, reports
        assert all(r['reason'] == FOREIGN_PUBLISHER and r['topic'] == '/sensors/shear' and len(r['gid']) == 32
                   and r['publisher'] in ('gazebo', UNNAMED) for r in reports)
        executor.shutdown()
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)
