"""The vision node's own per-frame cost, with a core to itself: frames fed at the camera's rate.

    python bench/bench_vision_node.py [--seconds 10] [--rate 120] [--busy 0]

The bench renders the 6 rad/s circle (R = 0.06 m, plate +-4 deg, as bench_vision.py) ahead of
time, starts the vision node as a process of its own on loopback DDS, and publishes one
plate/joint_states and one 320x240 bgr8 camera/image_raw per frame at --rate Hz of wall time
(stamped with the wall clock; frames best effort like a camera driver's, joint states
reliable like the ballplate driver's), reading ball/state back. It
prints the node's detection + estimation cost per frame (wall and CPU time, p50/p99, which the
node logs at exit), frame stamp -> estimate received (p50/p99: transport + decode + tracking +
publish), and the frames the node answered.

Inside a lockstep graph (bench_camera_loop.py) the same node shares two vCPUs with five other
processes and its wall time includes the time it waits for a core; this bench measures what the
node costs where it has one. --busy N adds N processes spinning a CPU-bound loop, to see the
difference contention makes.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import time

import numpy as np
from bench_camera_loop import VISION_COST
from bench_vision import circle_state

from ballplate_common.testing import loopback_env

BUSY_LOOP = 'while True:\n    pass\n'


def circle_frames(count: int, rate: float):
    """(q, qd) of the benchmark circle at each frame, and the frames the virtual camera renders."""
    from ballplate_sim.camera import VirtualCamera

    cam = VirtualCamera()
    rng = np.random.default_rng(0)
    states = [circle_state(k / rate) for k in range(count)]
    images = [cam.render(q, qd, rng).tobytes() for q, qd in states]
    return states, images, cam.camera


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=10.0, help='seconds of frames')
    parser.add_argument('--rate', type=float, default=120.0, help='frames per second')
    parser.add_argument('--busy', type=int, default=0, help='CPU-bound processes running alongside')
    args = parser.parse_args()

    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image, JointState

    from ballplate_common import cdr

    count = int(args.seconds * args.rate)
    states, images, camera = circle_frames(count, args.rate)
    env = loopback_env(
        ROS_DOMAIN_ID=os.environ.get('ROS_DOMAIN_ID', str(random.randint(100, 200))), PYTHONUNBUFFERED='1'
    )
    os.environ.update(env)  # this process's participant too
    node_proc = subprocess.Popen(
        [sys.executable, '-m', 'ballplate_vision.vision_node'],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    busy = [subprocess.Popen([sys.executable, '-c', BUSY_LOOP]) for _ in range(args.busy)]
    rclpy.init()
    feeder = rclpy.create_node('vision_feeder')
    try:
        pub_image = feeder.create_publisher(Image, 'camera/image_raw', qos_profile_sensor_data)
        pub_joints = feeder.create_publisher(JointState, 'plate/joint_states', 10)  # reliable, as the driver's
        received: dict[int, int] = {}  # frame stamp ns -> receive time ns

        def on_state(data: bytes) -> None:  # raw=True: the serialised message
            received.setdefault(cdr.decode_odometry(data).stamp_ns, time.time_ns())

        feeder.create_subscription(Odometry, 'ball/state', on_state, 10, raw=True)
        deadline = time.monotonic() + 30.0
        while (
            pub_image.get_subscription_count() == 0
            or pub_joints.get_subscription_count() == 0
            or feeder.count_publishers('ball/state') == 0
        ):
            if time.monotonic() > deadline or node_proc.poll() is not None:
                raise RuntimeError('the vision node did not come up')
            rclpy.spin_once(feeder, timeout_sec=0.05)
        time.sleep(0.5)  # let the reverse direction match too
        stamps = []
        period_ns = int(1e9 / args.rate)
        next_ns = time.monotonic_ns()
        for (q, qd), pixels in zip(states, images, strict=True):
            stamp_ns = time.time_ns()
            pub_joints.publish(
                cdr.encode_joint_state(stamp_ns, 'plate', ['plate_x', 'plate_y'], (q[2], q[3]), (qd[2], qd[3]))
            )
            pub_image.publish(
                cdr.encode_image(
                    stamp_ns, camera.frame_id, camera.height, camera.width, 'bgr8', camera.width * 3, pixels
                )
            )
            stamps.append(stamp_ns)
            next_ns += period_ns
            while True:
                left = next_ns - time.monotonic_ns()
                if left <= 0:
                    break
                rclpy.spin_once(feeder, timeout_sec=left * 1e-9)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            rclpy.spin_once(feeder, timeout_sec=0.05)
    finally:
        for proc in busy:
            proc.kill()
        node_proc.send_signal(signal.SIGINT)
        log, _ = node_proc.communicate(timeout=20)
        feeder.destroy_node()
        rclpy.try_shutdown()
    cost = VISION_COST.search(log)
    if cost is None:
        raise RuntimeError(f'the vision node did not report its cost:\n{log}')
    wall50, wall99, cpu50, cpu99 = (float(v) for v in cost.groups())
    latency = np.array([received[s] - s for s in stamps if s in received]) * 1e-6
    print(
        f'{count} frames 320x240 at {args.rate:g} Hz fed to the vision node'
        f'{f" beside {args.busy} busy process(es)" if args.busy else ""}; {latency.size} answered'
    )
    print(
        f'  detection+estimation per frame in the node: wall p50 {wall50:.3f} ms, p99 {wall99:.3f} ms; '
        f'CPU p50 {cpu50:.3f} ms, p99 {cpu99:.3f} ms (target p99 <= 1 ms)'
    )
    if latency.size:
        p50, p99 = np.percentile(latency, [50, 99])
        print(f'  frame stamp -> estimate received: p50 {p50:.2f} ms, p99 {p99:.2f} ms')


if __name__ == '__main__':
    main()
