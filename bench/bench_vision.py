"""Camera-path cost at 320x240: virtual-camera render, and detection + estimation per frame.

    python bench/bench_vision.py [--frames N] [--pace SECONDS]

Runs the 6 rad/s, R = 0.06 m circle (plate tilting +-4 deg) and prints p50/p99 in ms, plus the
tracking error against the rendered ground truth. Targets: render <= 0.5 ms, tracking p99 <= 1 ms.
Frames go back to back; --pace 0.008 sleeps that long before each tracked frame, as a node that
waits for the next 120 Hz frame does (on this VM a core left idle that long comes back with cold
caches and every stage runs ~3x slower: bench_vision_node.py measures the node itself).
"""

import argparse
import math
import time

import numpy as np

from ballplate_sim.camera import VirtualCamera
from ballplate_vision.tracker import BallTracker

CIRCLE_RATE, CIRCLE_RADIUS, CIRCLE_TILT = 6.0, 0.06, math.radians(4.0)


def circle_state(t: float) -> tuple[np.ndarray, np.ndarray]:
    """q = [x, y, theta_x, theta_y] and qd of the benchmark circle at time t."""
    w, R, A = CIRCLE_RATE, CIRCLE_RADIUS, CIRCLE_TILT
    c, s = math.cos(w * t), math.sin(w * t)
    return (np.array([R * c, R * s, -A * s, A * c]), np.array([-R * w * s, R * w * c, -A * w * c, -A * w * s]))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument('--frames', type=int, default=2400)
    parser.add_argument('--pace', type=float, default=0.0, help='seconds of sleep before each tracked frame')
    parser.add_argument('--figures', help='directory to write vision_frame.png and vision_error.png into')
    args = parser.parse_args()
    cam = VirtualCamera()
    tracker = BallTracker(cam.camera)
    rng = np.random.default_rng(0)
    cam.render([0, 0, 0, 0])  # JIT warm-up
    render_ms, track_ms, render_static_ms, pos_err, vel_err, times = [], [], [], [], [], []
    for k in range(args.frames):
        t = k / 120.0
        q, qd = circle_state(t)
        q_in, qd_in = q.tolist(), qd.tolist()  # render takes sequences of floats
        t0 = time.perf_counter()
        img = cam.render(q_in, qd_in, rng)
        render_ms.append(1e3 * (time.perf_counter() - t0))
        if args.pace:
            time.sleep(args.pace)
        t1 = time.perf_counter()
        res = tracker.process(img, t, q[2], q[3])
        track_ms.append(1e3 * (time.perf_counter() - t1))
        if k >= 24 and res.position is not None:
            pos_err.append(res.position - q[:2])
            vel_err.append(res.velocity - qd[:2])
            times.append(t)
        if k == 30:
            frame = img.copy()
    still = [0.05, -0.03, 0.0, 0.0]
    for _ in range(args.frames // 4):
        t0 = time.perf_counter()
        cam.render(still, None, rng)
        render_static_ms.append(1e3 * (time.perf_counter() - t0))

    def pct(v):
        p50, p99 = np.percentile(v, [50, 99])
        return f'{p50:.3f} / {p99:.3f}'

    def rms(e):
        return math.sqrt(np.mean(np.sum(np.square(e), axis=1)))

    print(f'frames: {args.frames} (320x240, circle 6 rad/s R=0.06 m, plate +-4 deg)')
    print(f'render, moving plate    p50/p99 ms: {pct(render_ms)}  (background redraws: {cam.background_renders})')
    print(f'render, plate at rest   p50/p99 ms: {pct(render_static_ms)}')
    print(
        f'detect+estimate         p50/p99 ms: {pct(track_ms)}'
        f'{f"  (core idle {args.pace * 1e3:g} ms before each frame)" if args.pace else ""}'
    )
    print(f'position RMS error mm: {1e3 * rms(pos_err):.3f}   velocity RMS error mm/s: {1e3 * rms(vel_err):.1f}')
    if args.figures:
        write_figures(args.figures, frame, np.array(times), np.array(pos_err), np.array(vel_err))


def write_figures(directory, frame, times, pos_err, vel_err):
    import os

    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    os.makedirs(directory, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    ax.imshow(frame[:, :, ::-1], interpolation='nearest')
    ax.set_title('virtual camera, 320x240 (circle 6 rad/s, plate tilting)')
    fig.savefig(os.path.join(directory, 'vision_frame.png'), dpi=100, bbox_inches='tight')
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    sel = times < 2.0
    axes[0].plot(times[sel], 1e3 * pos_err[sel, 0], label='x')
    axes[0].plot(times[sel], 1e3 * pos_err[sel, 1], label='y')
    axes[0].set_ylabel('position error, mm')
    axes[0].legend()
    axes[1].plot(times[sel], 1e3 * vel_err[sel, 0], label='vx')
    axes[1].plot(times[sel], 1e3 * vel_err[sel, 1], label='vy')
    axes[1].set_ylabel('velocity error, mm/s')
    axes[1].set_xlabel('t, s')
    axes[1].legend()
    fig.savefig(os.path.join(directory, 'vision_error.png'), dpi=100, bbox_inches='tight')


if __name__ == '__main__':
    main()
