"""Reliability (fault-injection) tests: every DDS graph gets its own ROS domain in 160–199, away
from tests/sim (121–166 by its own formula, rarely this high) and tests/tools (60–99)."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from reliability_helpers import next_domain  # noqa: E402


@pytest.fixture
def domain_id():
    return next_domain()
