"""The simulator node's wait lists (wait_for.readers / wait_for.writers), as real processes on DDS
over loopback in a domain of the test's own."""

from __future__ import annotations

import subprocess
import sys

import pytest

from ballplate_common.testing import graph_env

pytestmark = pytest.mark.integration

SIM = [sys.executable, '-m', 'ballplate_sim.sim_node', '--ros-args']

READER = r"""
import sys, time
import rclpy
from sensor_msgs.msg import JointState
rclpy.init()
node = rclpy.create_node(sys.argv[2] if len(sys.argv) > 2 else 'reader')
got = []
node.create_subscription(JointState, 'plate/joint_states', lambda msg: got.append(msg), 10)
deadline = time.monotonic() + 60
while rclpy.ok() and len(got) < int(sys.argv[1]) and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.1)
print('received', len(got), flush=True)
"""


@pytest.mark.parametrize(
    'param, entry, message',
    [
        ('wait_for.readers', 'plate/joint_states', "'plate/joint_states' is not TOPIC:COUNT"),
        ('wait_for.writers', 'plate/effort_command:-2', "'plate/effort_command:-2': COUNT must be >= 0"),
        ('wait_for.readers', 'plate joint:1', "'plate joint:1': 'plate joint' is not a valid topic name"),
    ],
)
def test_a_bad_entry_exits_2_naming_it(param, entry, message):
    proc = subprocess.run(
        SIM + ['-p', f'{param}:=["/clock:1", "{entry}"]'], env=graph_env(), capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert f'sim: error: {param}: {message}' in proc.stderr, proc.stderr[-2000:]


@pytest.mark.parametrize(
    'ros_args, topic',
    [
        ([], '/plate/joint_states'),
        (['-r', '__ns:=/rig'], '/rig/plate/joint_states'),  # relative: in the node's namespace
        (['-r', 'plate/joint_states:=/elsewhere/joints'], '/elsewhere/joints'),  # the node's own remapping
    ],
    ids=['root', 'namespace', 'remapped'],
)
def test_an_unmet_list_times_out_naming_what_is_missing(ros_args, topic):
    proc = subprocess.run(
        SIM
        + ros_args
        + [
            '-p',
            'wait_for.readers:=["plate/joint_states:1", "/clock:0"]',
            '-p',
            'wait_for.writers:=["plate/effort_command:0"]',
            '-p',
            'startup_timeout:=1.0',
        ],
        env=graph_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert f'graph not ready after 1 s: {topic} has 0 of 1 readers\n' in proc.stderr, proc.stderr[-2000:]
    assert f'waiting for {topic}:1 readers, /clock:0 readers, ' in proc.stderr, proc.stderr[-2000:]


def run_sim(env, *params: str) -> subprocess.CompletedProcess:
    """The simulator node with `params` ('name:=value' each), to its end."""
    return subprocess.run(
        SIM + [word for param in params for word in ('-p', param)], env=env, capture_output=True, text=True, timeout=120
    )


def test_the_lists_replace_the_reader_counts():
    # One reader of joint_states and no controller at all: the rule of wait_for_subscribers (2
    # readers, 2 command writers by default) would never start; the list starts the run, which
    # steps on zero torque (command_timeout 10 ms) to its end: 5 steps, 6 samples.
    env = graph_env()
    reader = subprocess.Popen([sys.executable, '-c', READER, '6'], env=env, stdout=subprocess.PIPE, text=True)
    try:
        sim = run_sim(
            env,
            'wait_for.readers:=["plate/joint_states:1"]',
            'duration:=0.05',
            'on_missing_command:=zero',
            'command_timeout:=0.01',
        )
        out = reader.communicate(timeout=60)[0]
    finally:
        if reader.poll() is None:
            reader.kill()
    assert sim.returncode == 0, sim.stderr[-2000:]
    assert 'waiting for /plate/joint_states:1 readers\n' in sim.stderr, sim.stderr[-2000:]
    assert 'finished: 0.05 s simulated' in sim.stderr and "'steps': 5," in sim.stderr, sim.stderr[-2000:]
    assert out.strip() == 'received 6'


def test_an_observer_does_not_stand_in_for_a_reader_waited_for():
    # The viewer reads joint_states too: counted, it met "joint_states:1" with no controller up
    # (a --view run started with a controller that had not subscribed yet, zero torques)
    env = graph_env()
    viewer = subprocess.Popen(
        [sys.executable, '-c', READER, '1000', 'viewer'], env=env, stdout=subprocess.PIPE, text=True
    )
    try:
        sim = run_sim(
            env, 'wait_for.readers:=["plate/joint_states:1"]', 'wait_for.observers:=[viewer]', 'startup_timeout:=3.0'
        )
    finally:
        viewer.kill()
        viewer.communicate()
    assert sim.returncode == 2, sim.stderr[-2000:]
    assert 'graph not ready after 3 s: /plate/joint_states has 0 of 1 readers' in sim.stderr, sim.stderr[-2000:]
