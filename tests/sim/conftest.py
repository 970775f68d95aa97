import pytest
from domains import free_domain


@pytest.fixture
def domain_id():
    """A ROS_DOMAIN_ID of its own for every DDS test, free when probed (tests/helpers/domains.py)."""
    return free_domain()
