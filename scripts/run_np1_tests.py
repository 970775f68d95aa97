#!/usr/bin/env python3
"""Run the ROS-free tests under numpy < 2, as the docker image has it (sets up .venv-np1 on first use).

The docker image keeps apt's numpy 1.26 (docker/constraints.txt: apt's ROS message extensions are
built against the numpy 1.x ABI) and pip resolves every other dependency against that constraint;
the pip path uses numpy 2. This venv is installed the way the image installs the project — the
non-ROS dependencies of pyproject.toml under docker/constraints.txt, the project with --no-deps —
and runs the tests of the ROS-free packages (ROS_FREE_TESTS), so numpy-2-only API in the cores or
the analysis fails CI. No ROS is installed here: a listed test that imports rclpy fails too.

Extra arguments go to pytest.
"""
import hashlib
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VENV = ROOT / '.venv-np1'
PYTHON = VENV / 'bin' / 'python'
CONSTRAINTS = ROOT / 'docker' / 'constraints.txt'
STAMP = VENV / '.installed'

# The tests of the ROS-free packages: the cores (starshade_env, starshade_gnc, starshade_sensing),
# the bag analysis, and the documentation's checked claims.
ROS_FREE_TESTS = [
    'tests/env',
    'tests/gnc',
    'tests/sensing',
    'tests/sim/bag/test_analysis.py',
    'tests/docs',
]


def _requirements() -> list[str]:
    """pyproject's dependencies without the ROS wheels; numpy unpinned (the constraint decides)."""
    deps = tomllib.loads((ROOT / 'pyproject.toml').read_text())['project']['dependencies']
    out = []
    for dep in deps:
        if dep.startswith('ros-'):
            continue
        out.append('numpy' if dep.replace(' ', '').startswith('numpy') else dep)
    return [*out, 'pytest>=8']


def _stamp() -> str:
    return hashlib.sha256((ROOT / 'pyproject.toml').read_bytes() + CONSTRAINTS.read_bytes()).hexdigest()


def ensure_venv() -> None:
    """Create or update .venv-np1 when pyproject.toml or the constraints changed."""
    if STAMP.is_file() and STAMP.read_text() == _stamp():
        return
    print(f'[setup] installing the ROS-free dependencies with numpy < 2 into {VENV} (first run only)',
          file=sys.stderr, flush=True)
    if not PYTHON.exists():
        subprocess.check_call([sys.executable, '-m', 'venv', str(VENV)])
    pip = [str(PYTHON), '-m', 'pip', 'install', '-q', '--disable-pip-version-check']
    subprocess.check_call([*pip, '-c', str(CONSTRAINTS), *_requirements()])
    subprocess.check_call([*pip, '--no-deps', '-e', str(ROOT)])
    numpy = subprocess.check_output([str(PYTHON), '-c', 'import numpy; print(numpy.__version__)'], text=True)
    if int(numpy.split('.')[0]) >= 2:
        sys.exit(f'[setup] {VENV} has numpy {numpy.strip()}: docker/constraints.txt should keep it below 2')
    STAMP.write_text(_stamp())


if __name__ == '__main__':
    ensure_venv()
    versions = subprocess.check_output(
        [str(PYTHON), '-c', 'import numpy, scipy; print(f"numpy {numpy.__version__}, scipy {scipy.__version__}")'],
        text=True).strip()
    print(f'[checks] ROS-free tests with {versions}', file=sys.stderr, flush=True)
    sys.exit(subprocess.call([str(PYTHON), '-m', 'pytest', '-q', '-rfE', '-p', 'no:cacheprovider',
                              *ROS_FREE_TESTS, *sys.argv[1:]], cwd=ROOT))
