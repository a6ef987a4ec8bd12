"""The floor under the graph figures: a bare rclpy ping-pong between processes on this machine.

    python bench/bench_pingpong.py [--count 5000] [--pongs 1 2] [--periods 0 0.01]

A ping process publishes a sensor_msgs/JointState stamped with its send time; each of --pongs
processes answers it at once with a JointState carrying the same stamp (like a controller
answering plate/joint_states); the ping takes the round trip when it holds every answer. Period
0 is back to back (the lockstep pattern), 0.01 s is one ping per 10 ms with the processes idle
in between (the real-time pattern at 100 Hz: on a VM an idle vCPU has to be woken for each
hop). Every process spins rclpy's EventsExecutor (BALLPLATE_EXECUTOR=single for the other) on
reliable volatile QoS, like the nodes. Prints p50/p90/p99/max of the round trip in ms.

    python bench/bench_pingpong.py --image 320x240 --pongs 1 --periods 0 0.01

--image WxH: the ping sends a bgr8 sensor_msgs/Image of that size instead (a camera frame; the
pongs answer with a JointState, as the vision node answers a frame with an estimate), and each
pong reports the page faults it takes per message (this bare pong takes 137 per 320x240 frame:
glibc maps and unmaps its three frame-sized buffers each time; the vision node in the graph,
whose heap is busier, does not: docs/graph.md, "Performance").
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import time
from dataclasses import dataclass, field

from ballplate_common.testing import loopback_env


@dataclass
class _PingState:
    seq: int = 0  #: the ping in flight (its stamp's seconds)
    answers: set[str] = field(default_factory=set)  #: the pongs that answered it
    sent: float = 0.0  #: perf_counter() when it was sent
    waiting: bool = False  #: not every pong answered yet


def executor():
    if os.environ.get('BALLPLATE_EXECUTOR', 'events') == 'single':
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor()
    from rclpy.experimental import EventsExecutor

    return EventsExecutor()


def pong(index: int, image: bool) -> None:
    import resource

    import rclpy
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import Image, JointState

    from ballplate_common import cdr

    rclpy.init()
    node = rclpy.create_node(f'pong{index}')
    pub = node.create_publisher(JointState, 'pong', 100)
    faults = {'count': 0, 'first': 0}

    def answer_stamp(stamp):
        out = JointState()
        out.header.stamp = stamp
        out.name = [f'pong{index}']
        out.effort = [0.0]
        pub.publish(out)
        faults['count'] += 1
        if faults['count'] == 100:  # after the warm-up
            faults['first'] = resource.getrusage(resource.RUSAGE_SELF).ru_minflt

    if image:

        def on_image(data):
            stamp_ns = cdr.decode_image(data).stamp_ns
            answer_stamp(Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000))

        node.create_subscription(Image, 'ping', on_image, 100, raw=True)
    else:

        def on_joint_state(msg: JointState) -> None:
            answer_stamp(msg.header.stamp)

        node.create_subscription(JointState, 'ping', on_joint_state, 100)
    ex = executor()
    ex.add_node(node)
    try:
        while rclpy.ok():
            ex.spin_once(timeout_sec=0.1)
    except BaseException:  # noqa: BLE001 - the parent ends it with SIGTERM/SIGINT
        pass
    if faults['count'] > 100:
        per = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults['first']) / (faults['count'] - 100)
        print(json.dumps({'faults_per_message': per}), flush=True)


def ping(count: int, pongs: int, period: float, image: tuple[int, int] | None) -> dict:
    import rclpy
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import Image, JointState

    from ballplate_common import cdr

    rclpy.init()
    node = rclpy.create_node('ping')
    pub = node.create_publisher(Image if image else JointState, 'ping', 100)
    state = _PingState()
    rtts = []

    def on_pong(msg):
        if msg.header.stamp.sec != state.seq:
            return
        state.answers.add(msg.name[0])
        if len(state.answers) == pongs:
            rtts.append(time.perf_counter() - state.sent)
            state.answers = set()
            state.seq += 1
            state.waiting = False

    node.create_subscription(JointState, 'pong', on_pong, 100)
    ex = executor()
    ex.add_node(node)
    deadline = time.monotonic() + 60
    while (
        pub.get_subscription_count() < pongs or node.count_publishers('pong') < pongs
    ) and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.05)
    t_end = time.monotonic() + 0.5  # let every endpoint match both ways
    while time.monotonic() < t_end:
        ex.spin_once(timeout_sec=0.05)
    msg = JointState()
    msg.name = ['plate_x', 'plate_y']
    msg.position = msg.velocity = msg.effort = [0.0, 0.0]
    pixels = bytes(range(256)) * (3 * image[0] * image[1] // 256 + 1) if image else b''
    next_send = time.monotonic()
    warmup = 100
    while state.seq < count + warmup:
        now = time.monotonic()
        if period > 0 and now < next_send:
            ex.spin_once(timeout_sec=next_send - now)
            continue
        msg.header.stamp = Time(sec=state.seq)
        if image:  # serialised like the simulator's frames (ballplate_common.cdr)
            w, h = image
            data = cdr.encode_image(
                state.seq * 1_000_000_000, 'camera', h, w, 'bgr8', 3 * w, memoryview(pixels)[: 3 * w * h]
            )
        state.waiting = True
        state.sent = time.perf_counter()
        pub.publish(data if image else msg)
        next_send += period
        give_up = time.monotonic() + 5
        while state.waiting and time.monotonic() < give_up:
            ex.spin_once(timeout_sec=0.1)
        if state.waiting:
            raise SystemExit(f'no answer to ping {state.seq} within 5 s')
    rtts = sorted(rtts[warmup:])

    def pick(q):
        return rtts[min(len(rtts) - 1, int(q * len(rtts)))] * 1e3

    return {
        'samples': len(rtts),
        'p50_ms': pick(0.5),
        'p90_ms': pick(0.9),
        'p99_ms': pick(0.99),
        'max_ms': rtts[-1] * 1e3,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--count', type=int, default=5000)
    ap.add_argument('--pongs', type=int, nargs='+', default=[1, 2])
    ap.add_argument('--periods', type=float, nargs='+', default=[0.0, 0.01])
    ap.add_argument('--image', help='send a bgr8 image of WxH (e.g. 320x240) instead of a JointState')
    ap.add_argument('--role', choices=('main', 'ping', 'pong'), default='main', help=argparse.SUPPRESS)
    ap.add_argument('--index', type=int, default=0, help=argparse.SUPPRESS)
    opts = ap.parse_args(argv)
    image: tuple[int, int] | None = None
    if opts.image:
        size = [int(v) for v in opts.image.lower().split('x')]
        if len(size) != 2:
            ap.error(f'--image must be WxH, got {opts.image!r}')
        image = (size[0], size[1])
    if opts.role == 'pong':
        pong(opts.index, image is not None)
        return 0
    if opts.role == 'ping':
        print(json.dumps(ping(opts.count, opts.pongs[0], opts.periods[0], image)), flush=True)
        return 0
    results = {}
    shape = ['--image', opts.image] if image else []
    for pongs in opts.pongs:
        for period in opts.periods:
            env = loopback_env(ROS_DOMAIN_ID=str(random.randint(100, 200)))
            children = [
                subprocess.Popen(
                    [sys.executable, __file__, '--role', 'pong', '--index', str(i), *shape],
                    env=env,
                    stdout=subprocess.PIPE,
                    text=True,
                )
                for i in range(pongs)
            ]
            try:
                out = subprocess.run(
                    [
                        sys.executable,
                        __file__,
                        '--role',
                        'ping',
                        '--count',
                        str(opts.count),
                        '--pongs',
                        str(pongs),
                        '--periods',
                        str(period),
                        *shape,
                    ],
                    env=env,
                    capture_output=True,
                    text=True,
                    timeout=600,
                )
            finally:
                for child in children:
                    child.terminate()
                reports = [child.communicate(timeout=20)[0] for child in children]
            if out.returncode != 0:
                raise SystemExit(f'ping failed: {out.stderr[-2000:]}')
            r = json.loads(out.stdout.strip().splitlines()[-1])
            faults = [
                json.loads(text.strip().splitlines()[-1])['faults_per_message'] for text in reports if text.strip()
            ]
            if faults:
                r['pong_faults_per_message'] = max(faults)
            key = f'{pongs}_pongs_period_{period}' + (f'_image_{opts.image}' if image else '')
            results[key] = r
            what = 'back to back' if period == 0 else f'every {period * 1e3:.0f} ms'
            sent = f'{opts.image} image, ' if image else ''
            print(
                f'{sent}{pongs} pong(s), {what:13s}: round trip p50 {r["p50_ms"]:.2f} ms, '
                f'p90 {r["p90_ms"]:.2f} ms, p99 {r["p99_ms"]:.2f} ms, max {r["max_ms"]:.2f} ms over '
                f'{r["samples"]}' + (f'; page faults per message in the pong {max(faults):.1f}' if faults else ''),
                flush=True,
            )
    print(json.dumps(results))
    return 0


if __name__ == '__main__':
    sys.exit(main())
