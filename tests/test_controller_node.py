"""A controller process fed bad input keeps running and commands zero torque.

Real process, real DDS on loopback: this test plays the simulator (joint samples), the vision
node (ball states, some NaN) and the reference node, and listens to the controller's commands.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time

import pytest

from ballplate_common.testing import claim_domain, loopback_dds_vars

pytestmark = pytest.mark.integration


@pytest.fixture
def ros_env():
    claim = claim_domain('test_controller_node')  # not a random one a running graph may hold
    os.environ.update(loopback_dds_vars())
    os.environ['ROS_DOMAIN_ID'] = str(claim.domain)
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    yield dict(os.environ), context
    rclpy.try_shutdown(context=context)
    claim.release()


def test_controller_fed_nan_keeps_running_and_publishes_zero_torque(ros_env):
    env, context = ros_env
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from ballplate_common.interfaces import REFERENCE_NAMES
    from ballplate_common.rosutil import ns_to_stamp

    proc = subprocess.Popen(
        [
            sys.executable,
            '-m',
            'ballplate_control.controller_node',
            '--ros-args',
            '-r',
            '__node:=controller_x',
            '-p',
            "axis:='x'",
            '-p',
            'mode:=aflnn',
            '-p',
            'sync_inputs:=latest',
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    node = Node('fake_graph', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    commands, diagnostics = [], []
    reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    ref_qos = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(JointState, 'plate/effort_command', commands.append, reliable)
    node.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 10)
    pub_joints = node.create_publisher(JointState, 'plate/joint_states', reliable)
    pub_ball = node.create_publisher(Odometry, 'ball/state', reliable)
    pub_ref = node.create_publisher(JointState, 'reference/x', ref_qos)

    def spin_for(seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)

    def publish_sample(k, ball_x):
        stamp = ns_to_stamp(node.get_clock().now().nanoseconds)
        ref = JointState(name=list(REFERENCE_NAMES), position=[0.05, 0.0, 0.0, 0.0, 0.0])
        ref.header.stamp = stamp
        pub_ref.publish(ref)
        ball = Odometry()
        ball.header.stamp = stamp
        ball.header.frame_id, ball.child_frame_id = 'plate', 'ball'
        ball.pose.pose.position.x = ball_x
        pub_ball.publish(ball)
        spin_for(0.005)
        js = JointState(name=['plate_x', 'plate_y'], position=[0.0, 0.0], velocity=[0.0, 0.0])
        js.header.stamp = stamp
        pub_joints.publish(js)
        spin_for(0.02)

    try:
        deadline = time.monotonic() + 20
        while pub_ball.get_subscription_count() == 0 or pub_ref.get_subscription_count() == 0:
            assert time.monotonic() < deadline, 'controller did not come up'
            assert proc.poll() is None, proc.stdout.read()
            spin_for(0.1)
        # without a reference it does not read the samples (a simulator waiting for its readers
        # does not start): a sample then was a zero-torque answer
        spin_for(1.0)
        assert pub_joints.get_subscription_count() == 0, 'the controller reads samples before it has a reference'
        ref = JointState(name=list(REFERENCE_NAMES), position=[0.05, 0.0, 0.0, 0.0, 0.0])
        ref.header.stamp = ns_to_stamp(node.get_clock().now().nanoseconds)
        pub_ref.publish(ref)
        while pub_joints.get_subscription_count() == 0:
            assert time.monotonic() < deadline + 10, 'the controller did not read the samples after its reference'
            assert proc.poll() is None, proc.stdout.read()
            spin_for(0.1)
        spin_for(0.5)
        for k in range(20):  # healthy: ball 5 cm short of a 5 cm target
            publish_sample(k, 0.0)
        healthy = [c for c in commands if c.name == ['plate_y']]
        assert healthy and any(abs(c.effort[0]) > 1e-4 for c in healthy), 'no non-zero command while healthy'
        n_before = len(commands)
        for k in range(20):  # the ball state goes NaN
            publish_sample(k, math.nan)
        spin_for(1.5)  # a diagnostics period
        nan_answers = commands[n_before:]
        assert len(nan_answers) >= 15
        # the NaN ball state is rejected, the last good one ages past ball_timeout: zero torque
        assert all(c.effort[0] == 0.0 for c in nan_answers[-10:]), [c.effort[0] for c in nan_answers]
        assert proc.poll() is None, 'the controller died on NaN input'
        levels = [s.level for d in diagnostics for s in d.status if s.name == 'ballplate/controller_x']
        assert DiagnosticStatus.ERROR in levels, levels
        for k in range(10):  # and it recovers when the input is good again
            publish_sample(k, 0.0)
        assert any(abs(c.effort[0]) > 1e-4 for c in commands[-5:])
    finally:
        proc.terminate()
        try:
            out, _ = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
        node.destroy_node()
    assert proc.returncode == 0, out
    assert 'ball state rejected' in out
