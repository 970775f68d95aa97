"""Reliability (fault-injection) tests: every DDS graph gets a free ROS domain of its own
(tests/helpers/domains.py, through `reliability_helpers.start_run`). Runs that mostly wait are
started on a 2-thread pool at the beginning of the session (BACKGROUND_RUNS of the selected
modules)."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from reliability_helpers import Background


@pytest.fixture(scope='session')
def background(tmp_path_factory):
    bg = Background(tmp_path_factory)
    yield bg
    bg.close()


@pytest.fixture(scope='session', autouse=True)
def _start_background_runs(request):
    modules = []
    for item in request.session.items:
        if item.module not in modules:
            modules.append(item.module)
    runs = [(n, b) for m in modules for n, b in getattr(m, 'BACKGROUND_RUNS', {}).items()]
    if runs:
        bg = request.getfixturevalue('background')
        for name, body in runs:
            bg.submit(name, body)
