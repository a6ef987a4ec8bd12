"""The reference node under a lockstep /clock publishes each sample's reference as the clock
arrives, not when a sim-time timer happens to wake (a missed wake-up stalled a lockstep run for
the controllers' 2 s sync timeout, and they answered that sample with zero torque).

Real process, DDS on loopback: the test plays the simulator's /clock and listens on reference/x.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from ballplate_common.testing import graph_env

pytestmark = pytest.mark.integration


def test_a_clock_message_alone_releases_the_reference_one_period_ahead():
    env = graph_env()
    saved = dict(os.environ)
    os.environ.update(env)
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    context = rclpy.Context()
    rclpy.init(context=context)
    # rate 1 Hz: grid stamps 0, 1, 2 s; lookahead 0.01 s. A timer on the node's (sim) clock would
    # next fire at t = 1 s, so at t = 0.995 s only /clock itself can release the stamp 1.0 s.
    proc = subprocess.Popen(
        [
            sys.executable,
            '-m',
            'ballplate_control.reference_node',
            '--ros-args',
            '-p',
            'use_sim_time:=true',
            '-p',
            'scenario:=circle',
            '-p',
            'rate:=1.0',
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        node = Node('fake_sim', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        stamps: list[float] = []
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        node.create_subscription(
            JointState, 'reference/x', lambda m: stamps.append(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec), qos
        )
        clock = node.create_publisher(Clock, '/clock', QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))

        def spin_until(predicate, timeout):
            deadline = time.monotonic() + timeout
            while not predicate() and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
            return predicate()

        def tick(t):
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = int(t), int(round((t - int(t)) * 1e9))
            clock.publish(msg)

        assert spin_until(lambda: clock.get_subscription_count() >= 1 and 0.0 in stamps, 30), stamps
        # the node's time source reads /clock, and (the point of this test) so does the node itself
        spin_until(lambda: clock.get_subscription_count() >= 2, 5)
        for t in (0.5, 0.995):
            tick(t)
            executor.spin_once(timeout_sec=0.05)
        # the grid stamp 1.0 s is within 0.995 + 0.01: published on that /clock, with no timer due
        assert spin_until(lambda: 1.0 in stamps, 10), stamps
        assert stamps == [0.0, 1.0], 'one message per grid stamp, in order'
    finally:
        proc.terminate()
        out = proc.communicate(timeout=30)[0]
        rclpy.try_shutdown(context=context)
        os.environ.clear()
        os.environ.update(saved)
    assert 'Traceback' not in out, out
