"""First-use set-up shared by every script: create `.venv/` at the repository root, install the
project into it, and re-run the calling script with the venv's interpreter.

Why re-exec instead of asking the user to activate a venv: the README promises one command per job
on a fresh machine. The ROS wheels also re-exec the interpreter once at start-up
(ros-wheels-bootstrapper), so children must be started with the venv's own `sys.executable`.
"""
from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VENV = ROOT / '.venv'
_STAMP = VENV / '.installed-pyproject'


def _wanted_stamp() -> str:
    return hashlib.sha256((ROOT / 'pyproject.toml').read_bytes()).hexdigest()


def ensure_venv(hold_signals: bool = False) -> None:
    """Return when running inside the project's up-to-date venv; otherwise set it up and re-exec.

    `hold_signals`: block SIGINT and SIGTERM across the re-exec (a blocked signal stays pending
    through exec), for a script that unblocks them once its own handler is installed."""
    python = VENV / 'bin' / 'python'
    inside = Path(sys.prefix).resolve() == VENV.resolve()
    up_to_date = _STAMP.is_file() and _STAMP.read_text() == _wanted_stamp()
    if inside and up_to_date:
        return
    if not up_to_date:
        print(f'[setup] installing the project into {VENV} (first run only, ~1 min)', file=sys.stderr)
        if not python.exists():
            base = getattr(sys, '_base_executable', sys.executable) if inside else sys.executable
            subprocess.check_call([base, '-m', 'venv', str(VENV)])
        subprocess.check_call([str(python), '-m', 'pip', 'install', '-q', '--disable-pip-version-check',
                               '-e', f'{ROOT}[test]'])
        _STAMP.write_text(_wanted_stamp())
    env = dict(os.environ)
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)  # let the venv's own ROS bootstrap run
    env.pop('PYTHONHOME', None)
    if hold_signals:
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    os.execve(str(python), [str(python), *sys.argv], env)
