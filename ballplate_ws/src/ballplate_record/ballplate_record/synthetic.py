"""A synthetic run publisher for recorder tests and the benchmark (not part of a real run).

``python -m ballplate_record.synthetic --mode run --rate 200 --duration 3`` publishes the run's
topics with the layouts bag.py reads: the ball on a circle of radius R + delta (angular rate omega)
while the reference is the circle of radius R, so the analysis must find rms_radial = delta.
``--mode count`` publishes plain stamped messages on three topics (one of them best-effort) at
``--rate`` each, as fast as a 1 kHz timer lets it. Both wait for ``--subscribers`` subscriptions
on every topic, print {"started_ns": ...}, publish, and print one JSON line: messages published
per topic.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import rclpy
from nav_msgs.msg import Odometry
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from ballplate_common.interfaces import (
    INTERNALS_NAMES,
    JOINT_X,
    JOINT_Y,
    REFERENCE_NAMES,
    TOPIC_BALL_STATE,
    TOPIC_EFFORT_COMMAND,
    TOPIC_JOINT_STATES,
)

from .bag import TOPIC_INTERNALS, TOPIC_REFERENCE

COUNT_TOPICS = ('count/odometry', 'count/joint_states', 'count/best_effort')


def circle_derivatives(radius: float, omega: float, t: float) -> tuple[list, list]:
    """x_d, y_d and their first four time derivatives for (R cos wt, R sin wt)."""
    c, s = math.cos(omega * t), math.sin(omega * t)
    xs = [radius * omega**k * v for k, v in enumerate([c, -s, -c, s, c])]
    ys = [radius * omega**k * v for k, v in enumerate([s, c, -s, -c, s])]
    return xs, ys


def reference_msg(values: list, stamp=None) -> JointState:
    """A reference stack in the contract's layout (ballplate_common.interfaces.REFERENCE_NAMES)."""
    msg = JointState()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = 'plate'
    msg.name = list(REFERENCE_NAMES)
    msg.position = [float(v) for v in values]
    return msg


class SyntheticPublisher(Node):
    def __init__(self, opts):
        super().__init__('synthetic_publisher')
        self.opts = opts
        reliable = QoSProfile(depth=1000)
        if opts.mode == 'count':
            best_effort = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
            self.pubs = {
                COUNT_TOPICS[0]: self.create_publisher(Odometry, COUNT_TOPICS[0], reliable),
                COUNT_TOPICS[1]: self.create_publisher(JointState, COUNT_TOPICS[1], reliable),
                COUNT_TOPICS[2]: self.create_publisher(JointState, COUNT_TOPICS[2], best_effort),
            }
        else:
            self.pubs = {
                TOPIC_BALL_STATE: self.create_publisher(Odometry, TOPIC_BALL_STATE, reliable),
                TOPIC_JOINT_STATES: self.create_publisher(JointState, TOPIC_JOINT_STATES, reliable),
                TOPIC_EFFORT_COMMAND: self.create_publisher(JointState, TOPIC_EFFORT_COMMAND, reliable),
                TOPIC_REFERENCE['x']: self.create_publisher(JointState, TOPIC_REFERENCE['x'], reliable),
                TOPIC_REFERENCE['y']: self.create_publisher(JointState, TOPIC_REFERENCE['y'], reliable),
                TOPIC_INTERNALS['x']: self.create_publisher(JointState, TOPIC_INTERNALS['x'], reliable),
                TOPIC_INTERNALS['y']: self.create_publisher(JointState, TOPIC_INTERNALS['y'], reliable),
            }
        self.counts = {topic: 0 for topic in self.pubs}

    def matched(self) -> bool:
        return all(p.get_subscription_count() >= self.opts.subscribers for p in self.pubs.values())

    def publish_all(self, t: float) -> None:
        stamp = self.get_clock().now().to_msg()
        if self.opts.mode == 'count':
            odom = Odometry()
            odom.header.stamp = stamp
            odom.pose.pose.position.z = float(self.counts[COUNT_TOPICS[0]])
            js = JointState()
            js.header.stamp = stamp
            js.name = [JOINT_X, JOINT_Y]
            js.position = [float(self.counts[COUNT_TOPICS[1]]), 0.0]  # the publish index, as z
            for topic, msg in zip(COUNT_TOPICS, (odom, js, js), strict=True):
                self.pubs[topic].publish(msg)
                self.counts[topic] += 1
            return
        o = self.opts
        xs, ys = circle_derivatives(o.radius, o.omega, t)
        ball_r = o.radius + o.delta
        odom = Odometry()
        odom.header.stamp = stamp
        odom.header.frame_id, odom.child_frame_id = 'plate', 'ball'
        odom.pose.pose.position.x = ball_r * math.cos(o.omega * t)
        odom.pose.pose.position.y = ball_r * math.sin(o.omega * t)
        odom.twist.twist.linear.x = -ball_r * o.omega * math.sin(o.omega * t)
        odom.twist.twist.linear.y = ball_r * o.omega * math.cos(o.omega * t)
        joints = JointState()
        joints.header.stamp = stamp
        joints.name = [JOINT_X, JOINT_Y]
        joints.position = [0.01 * math.sin(t), 0.02 * math.cos(t)]
        joints.velocity = [0.01 * math.cos(t), -0.02 * math.sin(t)]
        joints.effort = [0.0, 0.0]
        msgs = [
            (TOPIC_BALL_STATE, odom),
            (TOPIC_JOINT_STATES, joints),
            (TOPIC_REFERENCE['x'], reference_msg(xs, stamp)),
            (TOPIC_REFERENCE['y'], reference_msg(ys, stamp)),
        ]
        for axis, joint in (('x', JOINT_Y), ('y', JOINT_X)):
            internals = JointState()
            internals.header.stamp = stamp
            internals.name = list(INTERNALS_NAMES)
            # tau = tau_afl + tau_nn, gains as after pre-training (Sect. 5), NN on after 1 s
            tau_afl, tau_nn = 0.1 * math.sin(t), 0.01 * math.cos(t)
            internals.position = [tau_afl + tau_nn, tau_afl, tau_nn, 1.0, 1.0, 0.1, 1.0 if t >= 1.0 else 0.0]
            command = JointState()
            command.header.stamp = stamp
            command.name = [joint]
            command.effort = [tau_afl + tau_nn]
            msgs += [(TOPIC_INTERNALS[axis], internals), (TOPIC_EFFORT_COMMAND, command)]
        for topic, msg in msgs:
            self.pubs[topic].publish(msg)
            self.counts[topic] += 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--mode', choices=('count', 'run'), default='run')
    ap.add_argument('--rate', type=float, default=200.0, help='Hz per topic')
    ap.add_argument('--duration', type=float, default=3.0, help='s of publishing')
    ap.add_argument('--subscribers', type=int, default=1)
    ap.add_argument('--match-timeout', type=float, default=20.0)
    ap.add_argument('--linger', type=float, default=1.0, help='s to stay up after the last message')
    ap.add_argument('--radius', type=float, default=0.06)
    ap.add_argument('--delta', type=float, default=0.002)
    ap.add_argument('--omega', type=float, default=6.0)
    opts = ap.parse_args(argv)
    rclpy.init()
    node = SyntheticPublisher(opts)
    try:
        deadline = time.monotonic() + opts.match_timeout
        while not node.matched():
            if time.monotonic() > deadline:
                print(json.dumps({'error': 'no subscriber matched'}), flush=True)
                return 2
            rclpy.spin_once(node, timeout_sec=0.02)
        print(json.dumps({'started_ns': time.time_ns()}), flush=True)
        period = 1.0 / opts.rate
        t0 = time.monotonic()
        k = 0
        # a sleep-paced loop, not a timer: a late tick publishes its backlog, so the count of
        # messages is exactly rate * duration whatever the scheduler does
        while k * period < opts.duration:
            now = time.monotonic() - t0
            while k * period <= now and k * period < opts.duration:
                node.publish_all(k * period)
                k += 1
            time.sleep(max(0.0, k * period - (time.monotonic() - t0)))
        end = time.monotonic() + opts.linger
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        print(json.dumps(node.counts), flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
