"""Camera in the loop: what the virtual camera and the vision node cost the graph.

    python bench/bench_camera_loop.py [--duration 8] [--realtime-duration 5] [--repeat N] [--seed 1] [--out DIR]

Runs scripts/sim.sh (AFLNN circle) four times (3N + 1 with --repeat N), one after the other:

1. lockstep without the camera (ball/state = the simulator's truth),
2. lockstep with the simulator rendering and publishing every frame and nothing else changed (no
   vision node, frames not recorded): what rendering costs a lockstep run,
3. lockstep with --camera (virtual camera -> vision node -> ball/state),
4. real time with --camera.

and prints: the real-time factor of runs 1-3 and the slow-downs against run 1 (the budget is 2x;
with --repeat N the three lockstep runs go round N times and the slow-downs are the medians of
each round's ratios, so a machine whose speed drifts between runs, as a shared VM's does, moves
both sides of a ratio alike); the vision
position error against the ground truth (RMS, p99, max; the truth is sampled every 10 ms and
interpolated to each frame's stamp with a cubic Hermite through its positions and velocities);
the tracking error of runs 1 and 2; in lockstep the age of the estimate a sample used (t_k minus
the newest frame stamp <= t_k: sampling, not processing); in real time, from the bag's receive
times, frame stamp -> estimate received, frame stamp -> the command answering the first sample
after the estimate, and sample -> command (what the loop has without a camera), p50/p99; and the
vision node's per-frame detection + estimation cost (it logs p50/p99 at exit).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from ballplate_common.testing import graph_env

REPO = Path(__file__).resolve().parents[1]
SIM_SH = REPO / 'scripts' / 'sim.sh'
FINISHED = re.compile(r'finished: ([0-9.]+) s simulated in ([0-9.]+) s wall')
VISION_COST = re.compile(
    r'detection\+estimation p50 ([0-9.]+) ms, p99 ([0-9.]+) ms '
    r'\(CPU time p50 ([0-9.]+) ms, p99 ([0-9.]+) ms\)'
)


# the simulator renders and publishes every frame (ball/state stays its own); the recorder leaves
# the frames out, as sim.sh --camera does
RENDER_ONLY = """sim:
  ros__parameters:
    camera.enable: true
recorder:
  ros__parameters:
    topics: [/clock, /plate/joint_states, /plate/effort_command, /ball/state, /reference/x, /reference/y,
             /controller/x/internals, /controller/y/internals, /camera/camera_info, /diagnostics]
"""


def run_graph(out: Path, *options: str, timeout: float = 600.0, allow_failure: bool = False) -> dict:
    """One scripts/sim.sh run on a DDS domain of its own; its metrics and real-time factor."""
    env = graph_env()  # a claimed domain (sim.sh refuses a random one another run holds)
    proc = subprocess.run(
        [str(SIM_SH), *options, '--out', str(out)], env=env, capture_output=True, text=True, timeout=timeout
    )
    if proc.returncode != 0 and not (allow_failure and (out / 'metrics.json').exists()):
        raise RuntimeError(f'sim.sh {" ".join(options)} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}')
    sim_log = (out / 'logs' / 'sim.log').read_text()
    found = FINISHED.search(sim_log)
    result = {
        'metrics': json.loads((out / 'metrics.json').read_text()),
        'sim_log': sim_log,
        'returncode': proc.returncode,
    }
    if found:
        result['real_time_factor'] = float(found.group(1)) / float(found.group(2))
    vision_log = out / 'logs' / 'vision.log'
    if vision_log.exists():
        cost = VISION_COST.search(vision_log.read_text())
        if cost:
            result['vision_cost_ms'] = tuple(float(v) for v in cost.groups())  # wall p50, p99, CPU p50, p99
    return result


def hermite(t_knots: np.ndarray, p: np.ndarray, v: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Cubic Hermite interpolation of positions p (N, d) with derivatives v at times t_knots."""
    i = np.clip(np.searchsorted(t_knots, t, side='right') - 1, 0, len(t_knots) - 2)
    h = (t_knots[i + 1] - t_knots[i])[:, None]
    s = ((t - t_knots[i])[:, None]) / h
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    return h00 * p[i] + h10 * h * v[i] + h01 * p[i + 1] + h11 * h * v[i + 1]


def vision_error(
    run, settle_s: float = 0.0, estimates: str = 'ball/state', truth_topic: str = 'ground_truth/ball/state'
) -> tuple[np.ndarray, np.ndarray]:
    """(stamps, |estimate - truth| in m) at every estimate inside the truth's span (after settle_s)."""
    est, truth = run.get(estimates), run.get(truth_topic)
    _, first = np.unique(truth.t, return_index=True)  # a re-sent sample repeats its stamp
    truth_t, truth_p, truth_v = truth.t[first], truth['p'][first], truth['v'][first]
    inside = (est.t >= truth_t[0] + settle_s) & (est.t <= truth_t[-1])
    true_p = hermite(truth_t, truth_p, truth_v, est.t[inside])
    return est.t[inside], np.linalg.norm(est['p'][inside] - true_p, axis=1)


def estimate_age_lockstep(run) -> np.ndarray:
    """Per answered sample: t_k - the newest estimate stamp <= t_k (s), the camera's sampling delay."""
    est = np.sort(run.get('ball/state').t)
    samples = run.get('plate/effort_command:plate_y').t
    newest = est[np.clip(np.searchsorted(est, samples + 1e-9, side='right') - 1, 0, None)]
    return samples - newest


def realtime_latencies(run) -> dict[str, np.ndarray]:
    """From a real-time camera run's receive times (the recorder's clock = the stamps' clock)."""
    est = run.get('ball/state')
    joints = run.get('plate/joint_states')
    command = run.get('plate/effort_command:plate_y')
    order = np.argsort(est['log_t'])
    est_log, est_stamp = est['log_t'][order], est.t[order]
    cmd_by_stamp = dict(zip(np.round(command.t * 1e9).astype(np.int64), command['log_t'], strict=True))
    camera_to_command, sample_to_command = [], []
    for stamp, received in zip(joints.t, joints['log_t'], strict=True):
        answer = cmd_by_stamp.get(int(round(stamp * 1e9)))
        used = np.searchsorted(est_log, received, side='right') - 1  # newest estimate already in
        if answer is None or used < 0:
            continue
        camera_to_command.append(answer - est_stamp[used])
        sample_to_command.append(answer - stamp)
    return {
        'frame_to_estimate': est['log_t'] - est.t,
        'frame_to_command': np.array(camera_to_command),
        'sample_to_command': np.array(sample_to_command),
    }


def pct(values: np.ndarray, scale: float = 1e3) -> str:
    values = np.asarray(values) * scale
    return f'p50 {np.percentile(values, 50):.2f}, p99 {np.percentile(values, 99):.2f} ms'


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=8.0, help='simulated seconds of the lockstep runs')
    parser.add_argument('--realtime-duration', type=float, default=5.0, help='seconds of the real-time run (0: skip)')
    parser.add_argument('--repeat', type=int, default=1, help='rounds of the three lockstep runs')
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--out', type=Path, help='keep the runs here (default: a temporary directory)')
    args = parser.parse_args()
    from ballplate_record.bag import load_run

    base = args.out or Path(tempfile.mkdtemp(prefix='bench_camera_loop_'))
    common = [
        '--scenario',
        'circle',
        '--controller',
        'aflnn',
        '--duration',
        str(args.duration),
        '--seed',
        str(args.seed),
    ]
    rounds = []
    base.mkdir(parents=True, exist_ok=True)
    render_only = base / 'render_only.yaml'
    render_only.write_text(RENDER_ONLY)
    for k in range(max(1, args.repeat)):
        suffix = f'_{k}' if args.repeat > 1 else ''
        rounds.append(
            {
                name: run_graph(base / f'lockstep_{name}{suffix}', *common, *options)
                for name, options in (
                    ('truth', ()),
                    ('render', ('--params', str(render_only))),
                    ('camera', ('--camera',)),
                )
            }
        )
    rtf = {name: np.array([r[name].get('real_time_factor', np.nan) for r in rounds]) for name in rounds[0]}
    truth, camera = rounds[-1]['truth'], rounds[-1]['camera']
    last = f'_{len(rounds) - 1}' if args.repeat > 1 else ''
    cam_run = load_run(base / f'lockstep_camera{last}' / 'run.mcap')
    _, err = vision_error(cam_run, settle_s=0.2)
    age = estimate_age_lockstep(cam_run)

    def fmt(v):
        return ', '.join(f'{x:.2f}' for x in v)

    print(f'lockstep, {args.duration:g} s AFLNN circle, seed {args.seed}, {len(rounds)} round(s) ({base})')
    print(
        f'  real-time factor: ground truth {fmt(rtf["truth"])}x; rendering only {fmt(rtf["render"])}x; '
        f'camera in the loop {fmt(rtf["camera"])}x'
    )
    print(
        f"  slow-down (median of the rounds' ratios): rendering {np.median(rtf['truth'] / rtf['render']):.2f}x; "
        f'camera in the loop {np.median(rtf["truth"] / rtf["camera"]):.2f}x (budget 2x)'
    )
    timing = re.search(r'frame render\+publish p50 [0-9.]+ ms', rounds[-1]['render']['sim_log'])
    if timing:
        print(f'  rendering only, sim: {timing.group(0)}')
    print(
        f'  vision position error vs truth (after 0.2 s): RMS {1e3 * np.sqrt(np.mean(err**2)):.3f} mm, '
        f'p99 {1e3 * np.percentile(err, 99):.3f} mm, max {1e3 * err.max():.3f} mm over {err.size} frames'
    )
    print(
        f'  tracking error RMS: ground truth run {1e3 * truth["metrics"]["rms_tracking_m"]:.2f} mm, '
        f'camera run {1e3 * camera["metrics"]["rms_tracking_m"]:.2f} mm'
    )
    print(f'  age of the estimate a sample used (sim time): mean {1e3 * age.mean():.2f} ms, {pct(age)}')
    if 'vision_cost_ms' in camera:
        print(
            '  vision node detection+estimation per frame: wall p50 {:.3f} ms, p99 {:.3f} ms; '
            'CPU p50 {:.3f} ms, p99 {:.3f} ms'.format(*camera['vision_cost_ms'])
        )
    timing = re.search(r'frame render\+publish .*', camera['sim_log'])
    if timing:
        print(f'  sim: {timing.group(0)}')
    if args.realtime_duration > 0:
        rt = run_graph(
            base / 'realtime_camera',
            '--scenario',
            'circle',
            '--controller',
            'aflnn',
            '--duration',
            str(args.realtime_duration),
            '--seed',
            str(args.seed),
            '--camera',
            '--realtime',
            allow_failure=True,
        )  # a loaded machine can starve a real-time loop into divergence
        lat = realtime_latencies(load_run(base / 'realtime_camera' / 'run.mcap'))
        print(
            f'real time, {args.realtime_duration:g} s with the camera'
            + ('' if rt['returncode'] == 0 else ' (the run DIVERGED; latencies up to then)')
        )
        print(f'  frame stamp -> estimate received: {pct(lat["frame_to_estimate"])}')
        print(f'  frame stamp -> command received (camera-to-command): {pct(lat["frame_to_command"])}')
        print(f'  sample stamp -> command received (the loop without the camera): {pct(lat["sample_to_command"])}')
        if 'vision_cost_ms' in rt:
            print(
                '  vision node detection+estimation per frame: wall p50 {:.3f} ms, p99 {:.3f} ms; '
                'CPU p50 {:.3f} ms, p99 {:.3f} ms'.format(*rt['vision_cost_ms'])
            )
        print(f'  tracking error RMS (real time, camera): {1e3 * rt["metrics"]["rms_tracking_m"]:.2f} mm')


if __name__ == '__main__':
    main()
