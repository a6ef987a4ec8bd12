"""Integration tests start real process trees (scripts/sim.sh, scripts/hw.sh). A test that fails
or times out must not leave them running: orphans load the 2 cores and, on a colliding
ROS_DOMAIN_ID, talk to the next test's graph."""
import os
import signal
from pathlib import Path

import pytest


def _pids_mentioning(text: str) -> list:
    pids = []
    for proc in Path('/proc').iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            cmdline = (proc / 'cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace')
        except OSError:
            continue
        if text in cmdline:
            pids.append(int(proc.name))
    return pids


@pytest.fixture(autouse=True)
def no_orphans(tmp_path):
    yield
    for pid in _pids_mentioning(str(tmp_path)):
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass


@pytest.fixture(autouse=True, scope='module')
def no_orphans_of_the_module(tmp_path_factory):
    """Module-scoped fixtures run graphs under the session's base temp: clean those up too."""
    yield
    for pid in _pids_mentioning(str(tmp_path_factory.getbasetemp())):
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
