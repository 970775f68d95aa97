"""topic_echo / topic_list: the ros2-compatible YAML formatter offline, and one live DDS echo."""
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from domains import free_domain
from ros_helpers import ros_node

from starshade_sim.live.echo import Format, get_field, import_message, to_csv, to_yaml

ROOT = Path(__file__).resolve().parents[3]


def _vector3stamped(k=3):
    from geometry_msgs.msg import Vector3Stamped
    m = Vector3Stamped()
    m.header.stamp.sec, m.header.stamp.nanosec = k, 5
    m.header.frame_id = 'formation'
    m.vector.x, m.vector.y, m.vector.z = 1e-05, 0.0, -2.5
    return m


def test_layout_matches_ros2_topic_echo():
    # The exact text `ros2 topic echo` prints for this message (PyYAML block style).
    assert to_yaml(_vector3stamped()) + '---\n' == (
        'header:\n  stamp:\n    sec: 3\n    nanosec: 5\n  frame_id: formation\n'
        'vector:\n  x: 1.0e-05\n  y: 0.0\n  z: -2.5\n---\n')


def test_odometry_round_trips():
    from nav_msgs.msg import Odometry
    m = Odometry()
    m.header.frame_id = 'formation'
    m.child_frame_id = 'starshade'
    m.pose.pose.position.x, m.pose.pose.position.z = 0.123456789012345, 38.8e6
    m.pose.covariance = np.arange(36, dtype=float) * 1e-3
    m.twist.twist.linear.y = float('nan')
    back = yaml.safe_load(to_yaml(m))
    assert list(back) == ['header', 'child_frame_id', 'pose', 'twist']
    assert back['pose']['pose']['position']['x'] == m.pose.pose.position.x
    assert back['pose']['pose']['position']['z'] == 38.8e6
    assert back['pose']['pose']['orientation'] == {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}
    assert back['pose']['covariance'] == list(m.pose.covariance)
    assert math.isnan(back['twist']['twist']['linear']['y'])
    assert back['child_frame_id'] == 'starshade'


def test_sequences_of_messages_and_bytes():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    arr = DiagnosticArray()
    arr.status = [DiagnosticStatus(level=DiagnosticStatus.WARN, name='estimator', message='rejected /sensors/shear: nan',
                                   values=[KeyValue(key='topic', value='/sensors/shear')])]
    text = to_yaml(arr)
    # byte fields print as one-character strings, as the CLI does ("\x01" for WARN).
    assert 'status:\n- level: "\\x01"\n  name: estimator\n' in text
    back = yaml.safe_load(text)
    s = back['status'][0]
    assert s['level'] == '\x01' and s['name'] == 'estimator'
    assert s['values'] == [{'key': 'topic', 'value': '/sensors/shear'}]


def test_truncation_like_the_cli():
    from std_msgs.msg import Float64MultiArray
    m = Float64MultiArray(data=[float(i) for i in range(200)])
    cut = yaml.safe_load(to_yaml(m))['data']
    assert cut[:128] == [float(i) for i in range(128)] and cut[128] == '...' and len(cut) == 129
    assert yaml.safe_load(to_yaml(m, Format(truncate=None)))["data"] == [float(i) for i in range(200)]


def test_field_selection_and_type_import():
    m = _vector3stamped()
    assert to_yaml(get_field(m, 'header.stamp.sec')) == '3\n'
    assert yaml.safe_load(to_yaml(get_field(m, 'vector'))) == {'x': 1e-05, 'y': 0.0, 'z': -2.5}
    with pytest.raises(ValueError, match="no 'nope'"):
        get_field(m, 'header.nope')
    assert import_message('geometry_msgs/msg/Vector3Stamped') is type(m)
    with pytest.raises(ValueError):
        import_message('no_such_pkg/msg/Thing')


def test_live_echo_and_list():
    domain = free_domain()
    from geometry_msgs.msg import Vector3Stamped
    with ros_node('echo_test_pub', domain) as (node, executor):
        pub = node.create_publisher(Vector3Stamped, '/gnc/delta_v_cmd', 10)
        proc = subprocess.Popen([sys.executable, str(ROOT / 'scripts' / 'topic_echo.py'), '/gnc/delta_v_cmd',
                                 '--count', '3', '--domain-id', str(domain), '--wait', '20'],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        k, deadline = 0, time.monotonic() + 40
        while proc.poll() is None and time.monotonic() < deadline:
            pub.publish(_vector3stamped(k))
            k += 1
            executor.spin_once(timeout_sec=0.05)
        out, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
        docs = [d for d in out.split('---\n') if d.strip()]
        assert len(docs) == 3 and out.endswith('---\n')
        for d in docs:
            back = yaml.safe_load(d)
            assert back['header']['frame_id'] == 'formation'
            assert back['vector'] == {'x': 1e-05, 'y': 0.0, 'z': -2.5}
        listed = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'topic_list.py'), '-t',
                                 '--domain-id', str(domain)], capture_output=True, text=True, timeout=30)
        assert '/gnc/delta_v_cmd [geometry_msgs/msg/Vector3Stamped]' in listed.stdout.splitlines()
        verbose = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'topic_list.py'), '-v',
                                  '--domain-id', str(domain)], capture_output=True, text=True, timeout=30)
        published = verbose.stdout.split('Subscribed topics:')[0]
        assert ' * /gnc/delta_v_cmd [geometry_msgs/msg/Vector3Stamped] 1 publisher' in published.splitlines()


def test_no_arr_and_no_str_placeholders_like_the_cli():
    from nav_msgs.msg import Odometry
    from std_msgs.msg import Float64MultiArray
    back = yaml.safe_load(to_yaml(Odometry(child_frame_id='starshade'), Format(no_arr=True, no_str=True)))
    assert back['pose']['covariance'] == '<array type: double[36]>'
    assert back['child_frame_id'] == '<string length: <9>>'
    assert back['header']['frame_id'] == '<string length: <0>>'
    seq = yaml.safe_load(to_yaml(Float64MultiArray(data=[1.0, 2.0]), Format(no_arr=True)))
    assert seq['data'] == '<sequence type: double, length: 2>'


def test_csv_like_the_cli():
    from std_msgs.msg import Float64MultiArray
    assert to_csv(_vector3stamped()) == '3,5,formation,1e-05,0.0,-2.5'
    m = Float64MultiArray(data=[float(i) for i in range(200)])
    line = to_csv(m)
    assert line.startswith('0,') and line.endswith(',126.0,127.0,...')   # layout: no dims, offset 0
    assert to_csv(m, Format(no_arr=True)) == '<sequence type: std_msgs/msg/MultiArrayDimension, length: 0>,0,' \
                                             '<sequence type: double, length: 200>'
