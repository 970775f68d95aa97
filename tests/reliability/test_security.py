"""DDS security on the pip path: the PyPI Fast DDS is built without the security plugins, so SROS2
cannot be used there (the docker/ image's apt ROS has it: docker/compose.secure.yaml). These tests
pin down what a user sees when they try."""
import os
import subprocess
import sys

import pytest
from reliability_helpers import ROOT, TIMEOUT_S, next_domain, run_pids, script

PROBE = "import rclpy; rclpy.init(); n = rclpy.create_node('security_probe'); print('NODE_OK'); rclpy.shutdown()"


def _probe(tmp_path, **env):
    e = dict(os.environ, ROS_DOMAIN_ID=str(next_domain()), **env)
    for k in ('ROS_SECURITY_ENABLE', 'ROS_SECURITY_STRATEGY', 'ROS_SECURITY_KEYSTORE', 'ROS_SECURITY_ENCLAVE_OVERRIDE'):
        if k not in env:
            e.pop(k, None)
    return subprocess.run([sys.executable, '-c', PROBE], capture_output=True, text=True, timeout=TIMEOUT_S, env=e,
                          cwd=tmp_path)


def _fake_keystore(path):
    """The layout rcl checks (enclaves/ with the six files); the contents are not valid certificates."""
    (path / 'enclaves').mkdir(parents=True)
    for f in ('identity_ca.cert.pem', 'cert.pem', 'key.pem', 'permissions_ca.cert.pem', 'governance.p7s',
              'permissions.p7s'):
        (path / 'enclaves' / f).write_text('not a certificate\n')
    return path


def test_without_security_a_node_starts(tmp_path):
    r = _probe(tmp_path)
    assert r.returncode == 0 and 'NODE_OK' in r.stdout, r.stderr


def test_enforce_with_a_missing_keystore_fails_in_rcl(tmp_path):
    r = _probe(tmp_path, ROS_SECURITY_ENABLE='true', ROS_SECURITY_STRATEGY='Enforce',
               ROS_SECURITY_KEYSTORE=str(tmp_path / 'no_keystore'))
    assert r.returncode != 0 and 'NODE_OK' not in r.stdout
    assert 'SECURITY ERROR' in r.stderr and 'does not exist' in r.stderr


def test_enforce_with_a_keystore_fails_because_fast_dds_has_no_security(tmp_path):
    """rcl accepts the keystore layout and hands it to Fast DDS, which has no security plugins."""
    r = _probe(tmp_path, ROS_SECURITY_ENABLE='true', ROS_SECURITY_STRATEGY='Enforce',
               ROS_SECURITY_KEYSTORE=str(_fake_keystore(tmp_path / 'keystore')))
    assert r.returncode != 0 and 'NODE_OK' not in r.stdout
    assert "This Fast DDS version doesn't have the security libraries" in r.stderr
    assert '-DSECURITY=ON' in r.stderr


def test_permissive_silently_runs_unsecured(tmp_path):
    """Permissive strategy + no usable keystore: the node starts with no security at all."""
    r = _probe(tmp_path, ROS_SECURITY_ENABLE='true', ROS_SECURITY_STRATEGY='Permissive',
               ROS_SECURITY_KEYSTORE=str(tmp_path / 'no_keystore'))
    assert r.returncode == 0 and 'NODE_OK' in r.stdout, r.stderr


@pytest.mark.slow
def test_run_formation_with_enforced_security_fails_before_any_node(tmp_path):
    out = tmp_path / 'o'
    env = dict(os.environ, ROS_SECURITY_ENABLE='true', ROS_SECURITY_STRATEGY='Enforce',
               ROS_SECURITY_KEYSTORE=str(tmp_path / 'no_keystore'))
    r = subprocess.run([*script('run_formation.py'), '--no-progress', '--duration', '20', '--out', str(out),
                        '--domain-id', str(next_domain())], capture_output=True, text=True, timeout=TIMEOUT_S, env=env)
    assert r.returncode == 1
    assert 'SECURITY ERROR' in r.stderr
    assert not (out / 'bag').exists() and not run_pids(out)
    assert (ROOT / 'docker' / 'compose.secure.yaml').is_file()      # where security does work
