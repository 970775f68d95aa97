import itertools
import os

import pytest

_domains = itertools.count(int(os.environ.get('STARSHADE_TEST_DOMAIN_BASE', '120')) + os.getpid() % 40)


@pytest.fixture
def domain_id():
    """A ROS_DOMAIN_ID of its own for every DDS test, so tests never see each other's graphs."""
    return next(_domains) % 200 + 1
