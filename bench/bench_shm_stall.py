#!/usr/bin/env python3
"""Does a stopped reader block a writer's publish()? Per Fast DDS profile of the writer.

    python bench/bench_shm_stall.py [--stops 130] [--stop-s 0.3] [--load 2] [--rate 1000]

A writer process publishes a JointState at --rate Hz and times each publish(); a reader process
(the project's default profile: shared memory + UDP on 127.0.0.1) takes them. The reader is
stopped (SIGSTOP) --stops times for --stop-s s each, at random moments. --load busy loops run
beside them (a loaded machine: the reader is then more often descheduled inside Fast DDS's
shared-memory port lock, which is what blocks the writer). Printed per writer profile
(``default``: config/fastdds_loopback.xml; ``loop``: config/fastdds_loopback_loop.xml, no shared
memory, what the real-time simulator, the driver and the emulated plate run on): publishes that
took > 50 ms, their longest, and the longest gap of a thread of the writer's process beside
the publishing one (rclpy holds the GIL through publish(): the whole process stands still).
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import time

from ballplate_common import netguard
from ballplate_common.testing import graph_env

WRITER = r"""
import sys, threading, time
import rclpy
from sensor_msgs.msg import JointState
from ballplate_common.rosutil import stream_qos
rclpy.init()
node = rclpy.create_node('stall_writer')
pub = node.create_publisher(JointState, 'stall_probe', stream_qos())
msg = JointState(name=['plate_x', 'plate_y'], position=[0.0, 0.0])
gap = [0.0]
def ticker():
    last = time.monotonic()
    while True:
        time.sleep(0.001)
        now = time.monotonic()
        gap[0], last = max(gap[0], now - last), now
threading.Thread(target=ticker, daemon=True).start()
while pub.get_subscription_count() == 0:
    time.sleep(0.01)
print('up', flush=True)
period, end, slow, longest = 1.0 / float(sys.argv[2]), time.monotonic() + float(sys.argv[1]), 0, 0.0
while time.monotonic() < end:
    start = time.monotonic()
    pub.publish(msg)
    took = time.monotonic() - start
    slow += took > 0.05
    longest = max(longest, took)
    time.sleep(period)
print(f'{slow} {longest:.3f} {gap[0]:.3f}', flush=True)
"""

READER = r"""
import rclpy
from sensor_msgs.msg import JointState
from ballplate_common.rosutil import stream_qos
rclpy.init()
node = rclpy.create_node('stall_reader')
node.create_subscription(JointState, 'stall_probe', lambda msg: None, stream_qos())
print('up', flush=True)
rclpy.spin(node)
"""


def measure(profile, stops: int, stop_s: float, rate: float, seed: int) -> tuple[int, float, float]:
    env = graph_env()
    rng = random.Random(seed)
    duration = stops * (stop_s + 0.125) + 3.0
    reader = subprocess.Popen([sys.executable, '-c', READER], env=env, stdout=subprocess.PIPE, text=True)
    writer_env = {**env, netguard.PROFILE_ENV: str(profile)}
    writer = subprocess.Popen(
        [sys.executable, '-c', WRITER, str(duration), str(rate)], env=writer_env, stdout=subprocess.PIPE, text=True
    )
    try:
        for proc in (reader, writer):
            assert proc.stdout is not None and proc.stdout.readline().strip() == 'up'
        time.sleep(1.0)
        for _ in range(stops):
            time.sleep(rng.uniform(0.05, 0.2))
            os.kill(reader.pid, signal.SIGSTOP)
            time.sleep(stop_s)
            os.kill(reader.pid, signal.SIGCONT)
        slow, longest, gap = writer.communicate(timeout=duration + 60)[0].split()
    finally:
        for proc in (reader, writer):
            proc.kill()
            proc.wait()
    return int(slow), float(longest), float(gap)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--stops', type=int, default=130)
    parser.add_argument('--stop-s', type=float, default=0.3)
    parser.add_argument('--load', type=int, default=2, help='busy loops beside the pair')
    parser.add_argument('--rate', type=float, default=1000.0, help='publishes per second')
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args()
    burners = [
        subprocess.Popen([sys.executable, '-c', 'while True: pass'], stdout=subprocess.DEVNULL)
        for _ in range(args.load)
    ]
    try:
        print(f'{args.stops} stops of the reader, {args.stop_s} s each, {args.load} busy loops beside')
        print(f'{"writer profile":<16} {"publishes > 50 ms":>18} {"longest publish":>16} {"longest GIL gap":>16}')
        for name, path in (('default', netguard.PROFILE_PATH), ('loop', netguard.LOOP_PROFILE_PATH)):
            slow, longest, gap = measure(path, args.stops, args.stop_s, args.rate, args.seed)
            print(f'{name:<16} {slow:>18} {longest * 1e3:>13.0f} ms {gap * 1e3:>13.0f} ms', flush=True)
    finally:
        for burner in burners:
            burner.kill()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
