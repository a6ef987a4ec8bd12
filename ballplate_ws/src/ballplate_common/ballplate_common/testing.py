"""Helpers for tests that start real process trees on DDS (the integration tests): an
environment on loopback with a domain of the test's own, and finding or killing what a run left
behind. Plain Python, no rclpy."""
from __future__ import annotations

import os
import random
import signal
from pathlib import Path


def graph_env(**extra) -> dict:
    """os.environ with loopback-only discovery and a random ROS_DOMAIN_ID (10-99)."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(random.randint(10, 99))
    env.update(extra)
    return env


def processes_mentioning(text: str) -> list:
    """PIDs of live processes (other than this one) whose command line contains text."""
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


def kill_leftovers(text: str) -> None:
    """SIGKILL whatever still mentions text, so a failed run cannot disturb later tests."""
    for pid in processes_mentioning(text):
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
