"""The vision node as a real process on loopback DDS, fed rendered frames by a second process."""

import json
import random
import signal
import subprocess
import sys
import textwrap

import pytest

from ballplate_common.testing import loopback_env

pytestmark = pytest.mark.integration

FEEDER = textwrap.dedent("""
    import json, time, numpy as np, rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image, JointState
    from nav_msgs.msg import Odometry
    from diagnostic_msgs.msg import DiagnosticArray
    from ballplate_sim.camera import VirtualCamera
    rclpy.init()
    n = rclpy.create_node('feeder')
    pub = n.create_publisher(Image, 'camera/image_raw', qos_profile_sensor_data)
    joints = n.create_publisher(JointState, 'plate/joint_states', 10)      # reliable, as the driver's
    odom, diags = [], []
    n.create_subscription(Odometry, 'ball/state', lambda m: odom.append(
        [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, m.pose.pose.position.x, m.pose.pose.position.y,
         m.header.frame_id, m.child_frame_id, m.pose.covariance[0], m.twist.covariance[7]]), 10)
    n.create_subscription(DiagnosticArray, '/diagnostics', lambda m: diags.append(m.status[0].message), 10)
    # wait for the node to subscribe
    deadline = time.time() + 20
    while pub.get_subscription_count() == 0 and time.time() < deadline:
        rclpy.spin_once(n, timeout_sec=0.05)
    cam = VirtualCamera()
    q = np.array([0.05, -0.04, 0.02, 0.03])
    for k in range(360):          # 3 s of 120 Hz sim time: 1.5 s visible, 0.75 s hidden, 0.75 s mono8
        js = JointState(name=['plate_x', 'plate_y'], position=[0.02, 0.03])
        js.header.stamp.sec, js.header.stamp.nanosec = k // 120, int((k % 120) / 120 * 1e9)
        joints.publish(js)
        img = cam.render(q, None, k, ball_visible=not 180 <= k < 270)
        enc = 'bgr8' if k < 270 else 'mono8'
        m = Image(height=240, width=320, encoding=enc, step=960, data=img.tobytes())
        m.header.stamp = js.header.stamp
        pub.publish(m)
        end = time.time() + 1 / 120
        while time.time() < end:
            rclpy.spin_once(n, timeout_sec=0.002)
    end = time.time() + 1.5
    while time.time() < end:
        rclpy.spin_once(n, timeout_sec=0.02)
    print(json.dumps({'odom': odom, 'diags': diags}))
    n.destroy_node(); rclpy.try_shutdown()
""")


def _node_fed_by(feeder_script: str, *node_args: str) -> tuple[dict, str]:
    """Start the vision node, run a feeder process against it; (the feeder's JSON, the node's log)."""
    env = loopback_env(ROS_DOMAIN_ID=str(random.randint(150, 230)), PYTHONUNBUFFERED='1')
    node = subprocess.Popen(
        [sys.executable, '-m', 'ballplate_vision.vision_node', '--ros-args', *node_args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        feeder = subprocess.run(
            [sys.executable, '-c', feeder_script], env=env, capture_output=True, text=True, timeout=60
        )
        assert feeder.returncode == 0, feeder.stderr
        result = json.loads(feeder.stdout.strip().splitlines()[-1])
    finally:
        node.send_signal(signal.SIGINT)
        log, _ = node.communicate(timeout=10)
    assert node.returncode == 0, log
    return result, log


def test_node_publishes_stops_when_lost_and_reports_bad_encoding_once():
    result, log = _node_fed_by(FEEDER, '-p', 'diagnostics_period:=0.25')
    odom = result['odom']
    assert len(odom) > 30, log
    t, x, y, frame, child, cov_p, cov_v = [o for o in odom if o[0] < 1.5][-1]  # last frame with the ball
    assert (frame, child) == ('plate', 'ball')
    assert abs(x - 0.05) < 1e-3 and abs(y + 0.04) < 1e-3
    assert 0 < cov_p < 1e-6 and cov_v > 0
    # ball hidden from 1.5 s: published while coasting (0.1 s), then nothing until the end
    assert max(o[0] for o in odom) < 1.5 + 0.1 + 1e-6
    assert any('lost' in d for d in result['diags'])
    assert any("unsupported image encoding 'mono8'" in d for d in result['diags'])
    assert log.count("unsupported image encoding 'mono8'") == 1, log
    # the joint states (reliable, as the driver publishes them) reached the node, each frame's own
    assert not any('no plate/joint_states' in d for d in result['diags']), result['diags']
    assert ' 0 without a current joint state' in log, log


LISTENER = textwrap.dedent("""
    import json, sys, time, rclpy
    from nav_msgs.msg import Odometry
    from diagnostic_msgs.msg import DiagnosticArray
    rclpy.init()
    n = rclpy.create_node('listener')
    odom, diags = [], []
    n.create_subscription(Odometry, 'ball/state', lambda m: odom.append(
        [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, m.pose.pose.position.x, m.pose.pose.position.y]), 100)
    n.create_subscription(DiagnosticArray, '/diagnostics', lambda m: diags.append(
        [m.status[0].message, {kv.key: kv.value for kv in m.status[0].values}]), 10)
    end = time.time() + float(sys.argv[1])
    while time.time() < end:
        rclpy.spin_once(n, timeout_sec=0.05)
    print(json.dumps({'odom': odom, 'diags': diags}))
    n.destroy_node(); rclpy.try_shutdown()
""")


def test_capture_input_reads_a_video_file_at_the_requested_rate(tmp_path):
    # input:=v4l2 through cv2.VideoCapture, with capture_api:=any reading a (lossless) video of
    # rendered frames in place of a camera: the capture path, its rate report and end of stream
    import cv2
    import numpy as np

    from ballplate_sim.camera import VirtualCamera

    video = tmp_path / 'ball.avi'
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*'FFV1'), 60.0, (320, 240))
    cam = VirtualCamera()
    for k in range(300):  # 5 s: discovery takes the first second or two
        writer.write(cam.render([0.05, -0.04, 0.0, 0.0], None, k))
    writer.release()
    env = loopback_env(ROS_DOMAIN_ID=str(random.randint(150, 230)), PYTHONUNBUFFERED='1')
    listener = subprocess.Popen(
        [sys.executable, '-c', LISTENER, '9'], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    node = subprocess.Popen(
        [
            sys.executable,
            '-m',
            'ballplate_vision.vision_node',
            '--ros-args',
            '-p',
            'input:=v4l2',
            '-p',
            f'device:={video}',
            '-p',
            'capture_api:=any',
            '-p',
            'requested_fps:=60.0',
            '-p',
            'diagnostics_period:=0.25',
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        out, err = listener.communicate(timeout=60)
        assert listener.returncode == 0, err
        result = json.loads(out.strip().splitlines()[-1])
    finally:
        node.send_signal(signal.SIGINT)
        log, _ = node.communicate(timeout=10)
    assert node.returncode == 0, log
    assert 'driver says 320x240@60' in log, log
    odom = np.array(result['odom'])
    assert 120 <= len(odom) <= 300, len(odom)  # the listener misses the frames before it matched
    assert np.abs(odom[10:, 1] - 0.05).max() < 0.5e-3 and np.abs(odom[10:, 2] + 0.04).max() < 0.5e-3
    gaps = np.diff(odom[:, 0])
    assert np.median(gaps) == pytest.approx(1 / 60, rel=0.2), 'frames paced at requested_fps, stamped on arrival'
    rates = [float(values['frame_rate_hz']) for _, values in result['diags'] if float(values['frame_rate_hz']) > 0]
    assert rates and max(rates) == pytest.approx(60, rel=0.25), rates
    # the end of the file: a clear error in the diagnostics, logged once
    assert any('read failed' in message for message, _ in result['diags'])
    assert log.count('read failed') == 1, log


AHEAD = textwrap.dedent("""
    import json, time, numpy as np, rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image, JointState
    from nav_msgs.msg import Odometry
    from ballplate_sim.camera import VirtualCamera
    rclpy.init()
    n = rclpy.create_node('feeder')
    pub = n.create_publisher(Image, 'camera/image_raw', qos_profile_sensor_data)
    joints = n.create_publisher(JointState, 'plate/joint_states', 10)
    odom = []
    n.create_subscription(Odometry, 'ball/state', lambda m: odom.append(
        [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, m.pose.pose.position.x, m.pose.pose.position.y,
         time.time()]), 10)
    deadline = time.time() + 20
    while (pub.get_subscription_count() == 0 or joints.get_subscription_count() == 0
           or n.count_publishers('ball/state') == 0) and time.time() < deadline:
        rclpy.spin_once(n, timeout_sec=0.05)
    end = time.time() + 0.5
    while time.time() < end:
        rclpy.spin_once(n, timeout_sec=0.02)
    cam = VirtualCamera()

    def spin(seconds):
        end = time.time() + seconds
        while time.time() < end:
            rclpy.spin_once(n, timeout_sec=0.005)

    def joint_state(t, angles):
        js = JointState(name=['plate_x', 'plate_y'], position=list(angles), velocity=[0.0, 0.0])
        js.header.stamp.sec, js.header.stamp.nanosec = 0, int(t * 1e9)
        joints.publish(js)

    def frame(t, angles):
        img = cam.render([0.05, -0.04, *angles], None, 0)
        m = Image(height=240, width=320, encoding='bgr8', step=960, data=img.tobytes())
        m.header.stamp.sec, m.header.stamp.nanosec = 0, int(t * 1e9)
        pub.publish(m)

    for k in range(3):                            # level plate, joint state before each frame
        joint_state(0.01 * k, (0.0, 0.0)); spin(0.02); frame(0.01 * k, (0.0, 0.0)); spin(0.05)
    frame(0.1, (0.2, -0.2))                       # the plate has tilted; its joint state comes later
    spin(0.04)
    sent = time.time()
    joint_state(0.1, (0.2, -0.2))
    spin(1.0)
    print(json.dumps({'odom': odom, 'joint_state_sent': sent}))
    n.destroy_node(); rclpy.try_shutdown()
""")


def test_a_frame_ahead_of_its_joint_state_waits_for_it():
    # frames and joint states travel on two topics: a frame that arrives before the joint state of
    # its time is held (joint_wait, 0.1 s) until it comes, and then tracked on the right angles
    # (on the previous, level ones the estimate would be off by ~5 mm)
    result, log = _node_fed_by(AHEAD)
    tilted = [o for o in result['odom'] if abs(o[0] - 0.1) < 1e-6]
    assert len(tilted) == 1, (result['odom'], log)
    _, x, y, received = tilted[0]
    assert received > result['joint_state_sent'], 'the estimate waited for the joint state'
    assert abs(x - 0.05) < 0.5e-3 and abs(y + 0.04) < 0.5e-3, (x, y)
    assert ' 0 without a current joint state (1 waited for one)' in log, log
