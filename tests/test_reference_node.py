"""The reference node under a lockstep /clock publishes each sample's reference as the clock
arrives, not when a sim-time timer happens to wake (a missed wake-up stalled a lockstep run for
the controllers' 2 s sync timeout, and they answered that sample with zero torque).

Real process, DDS on loopback: the test plays the simulator's /clock and listens on reference/x.
"""

from __future__ import annotations

import math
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


def test_figure8_parameters_reach_the_path_and_a_parameter_update_retargets_to_a_square():
    """-p size/omega shape the eight; set_parameters_atomically switches to a square (blend 0)."""
    env = graph_env()
    saved = dict(os.environ)
    os.environ.update(env)
    import rclpy
    from rcl_interfaces.srv import SetParametersAtomically
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    context = rclpy.Context()
    rclpy.init(context=context)
    proc = subprocess.Popen(
        [sys.executable, '-m', 'ballplate_control.reference_node', '--ros-args']
        + [
            w
            for arg in (
                'use_sim_time:=true',
                'scenario:=figure8',
                'size:=0.1',
                'omega:=1.0',
                'rate:=1.0',
                'blend_s:=0.0',
            )
            for w in ('-p', arg)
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
        refs: dict[str, dict[float, float]] = {'x': {}, 'y': {}}
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        for axis in refs:
            node.create_subscription(
                JointState,
                f'reference/{axis}',
                lambda m, a=axis: refs[a].__setitem__(
                    m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, m.position[0]
                ),
                qos,
            )
        clock = node.create_publisher(Clock, '/clock', QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        client = node.create_client(SetParametersAtomically, '/reference/set_parameters_atomically')

        def spin_until(predicate, timeout):
            deadline = time.monotonic() + timeout
            while not predicate() and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
            return predicate()

        def tick(t):
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = int(t), int(round((t - int(t)) * 1e9))
            clock.publish(msg)

        def at(stamp):
            return (refs['x'].get(stamp), refs['y'].get(stamp))

        def set_atomically(**values):
            request = SetParametersAtomically.Request()
            request.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
            future = client.call_async(request)
            assert spin_until(future.done, 20), 'no answer from set_parameters_atomically'
            return future.result().result

        ready = spin_until(lambda: clock.get_subscription_count() >= 2 and None not in at(0.0), 30)
        assert ready and client.wait_for_service(timeout_sec=10), refs
        assert at(0.0) == (0.0, 0.0)
        tick(0.995)  # releases the grid stamp 1.0 s (lookahead 0.01 s)
        assert spin_until(lambda: None not in at(1.0), 10), refs
        # x = size sin wt, y = (size/2) sin 2wt, size 0.1 m, w 1 rad/s
        assert at(1.0) == pytest.approx((0.1 * math.sin(1.0), 0.05 * math.sin(2.0)), abs=1e-12)

        switched = set_atomically(trajectory='square', side=0.1, period=4.0)
        assert switched.successful, switched.reason
        refused = set_atomically(period=0.0)  # in the node's range, but no square has it
        assert not refused.successful and 'period must be > 0' in refused.reason
        tick(1.995)
        assert spin_until(lambda: None not in at(2.0), 10), refs
        # the square starts at the switch (t = 0.995 s, the node's time): a quarter period (1 s)
        # later it rests at the (-, +) corner; the reference at 2.0 s is 5 ms into the next side,
        # s(5 ms / 1 s) = 35 (0.005)^4 of the way: 2e-8
        assert at(2.0) == pytest.approx((-0.05, 0.05), abs=1e-6)
    finally:
        proc.terminate()
        out = proc.communicate(timeout=30)[0]
        rclpy.try_shutdown(context=context)
        os.environ.clear()
        os.environ.update(saved)
    assert 'Traceback' not in out, out
    assert 'retargeted to' in out, out
