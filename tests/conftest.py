"""Integration tests start real process trees (scripts/sim.sh, scripts/hw.sh). A test that fails
or times out must not leave them running: orphans load the 2 cores and, on a colliding
ROS_DOMAIN_ID, talk to the next test's graph."""

import pytest

from ballplate_common.testing import kill_leftovers


@pytest.fixture(autouse=True)
def no_orphans(tmp_path):
    yield
    kill_leftovers(str(tmp_path))


@pytest.fixture(autouse=True, scope='module')
def no_orphans_of_the_module(tmp_path_factory):
    """Module-scoped fixtures run graphs under the session's base temp: clean those up too."""
    yield
    kill_leftovers(str(tmp_path_factory.getbasetemp()))
