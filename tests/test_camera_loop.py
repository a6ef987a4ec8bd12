"""Camera in the loop: scripts/sim.sh --camera, real processes, DDS on loopback, lockstep.

The virtual camera renders every 120 Hz frame, the vision node's estimate is the controllers'
ball/state, the simulator's truth is only recorded. Compared with the same scenario and seed run
on the truth itself.
"""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess

import numpy as np
import pytest


def _load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# the graph tests' helpers (scripts/sim.sh, a DDS domain per run, bag readers)
_graph = _load('_test_graph_helpers', __file__.rsplit('/', 1)[0] + '/test_graph.py')
REPO, SIM_SH, graph_env, read_bag, topic_counts, first_commands = (
    _graph.REPO,
    _graph.SIM_SH,
    _graph.graph_env,
    _graph.read_bag,
    _graph.topic_counts,
    _graph.first_commands,
)
DURATION = 8.0
SEED = 1
FRAMES = int(DURATION * 120) + 1  # frames at j / 120 s, j = 0..960, the last at t = 8 s
SAMPLES = int(round(DURATION / 0.01)) + 1


def _bench():
    return _load('bench_camera_loop', REPO / 'bench' / 'bench_camera_loop.py')


def _run(out, *options, timeout=240):
    return subprocess.run(
        [
            str(SIM_SH),
            '--scenario',
            'circle',
            '--controller',
            'aflnn',
            '--duration',
            str(DURATION),
            '--seed',
            str(SEED),
            '--out',
            str(out),
            *options,
        ],
        env=graph_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.fixture(scope='module')
def camera_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('circle_camera')
    return _run(out, '--camera'), out


@pytest.fixture(scope='module')
def truth_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('circle_truth')
    return _run(out), out


def test_frame_schedule_rounds_to_the_plant_step_grid():
    from ballplate_sim.sim_node import frame_steps

    # hand computation: j / 120 s on the 1 ms grid -> 0, 8, 17, 25, 33, 42, 50, 58 ms
    frames = frame_steps(120.0, 1e-3, -1, 0) + [
        f for k in range(6) for f in frame_steps(120.0, 1e-3, 10 * k, 10 * k + 10)
    ]
    assert [step for _, step in frames] == [0, 8, 17, 25, 33, 42, 50, 58]
    assert [j for j, _ in frames] == list(range(8))
    # every 10 ms control period holds at least one frame
    assert all(frame_steps(120.0, 1e-3, 10 * k, 10 * k + 10) for k in range(1200))


@pytest.mark.integration
def test_camera_run_records_truth_estimate_and_camera_info(camera_run):
    proc, out = camera_run
    assert proc.returncode == 0, proc.stdout + proc.stderr
    counts = topic_counts(out / 'run.mcap')
    run = read_bag(out / 'run.mcap')
    # distinct stamps, not messages: on a loaded machine the simulator re-sends a sample unanswered
    # for resend_period (0.2 s), with its stamp (CI once recorded 810 joint_states for 801 samples)
    assert np.unique(run.get('ground_truth/ball/state').t).size == SAMPLES
    assert np.unique(run.get('plate/joint_states').t).size == SAMPLES
    estimates = np.unique(run.get('ball/state').t).size
    assert estimates == FRAMES, 'one vision estimate per frame (the ball is never lost here)'
    (info,) = [stamps for topic, stamps in run.stamps.items() if topic.endswith('camera/camera_info')]
    assert np.unique(info).size == FRAMES
    assert '/camera/image_raw' not in counts, 'frames are recorded only with --record-images'
    sim_log = (out / 'logs' / 'sim.log').read_text()
    assert f"'frames': {FRAMES}" in sim_log and "'estimates_missed': 0" in sim_log, sim_log[-2000:]
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['metrics_from'].endswith('ground_truth/ball/state')
    assert not metrics['diverged']


@pytest.mark.integration
def test_estimates_are_stamped_at_the_frame_times(camera_run):
    proc, out = camera_run
    assert proc.returncode == 0, proc.stderr
    run = read_bag(out / 'run.mcap')
    stamps_ms = np.round(run.get('ball/state').t * 1e3).astype(int)
    expected = np.round(np.arange(FRAMES) * 1000.0 / 120.0).astype(int)
    assert np.array_equal(np.sort(stamps_ms), expected)


@pytest.mark.integration
def test_vision_estimate_follows_the_ground_truth(camera_run):
    proc, out = camera_run
    assert proc.returncode == 0, proc.stderr
    _, err = _bench().vision_error(read_bag(out / 'run.mcap'), settle_s=0.2)
    rms = float(np.sqrt(np.mean(err**2)))
    print(f'vision position error vs ground truth: RMS {rms * 1e3:.3f} mm, max {err.max() * 1e3:.3f} mm')
    # docs/vision.md: the moving-ball requirement is 1.5 mm; the rendered circle gave 0.15 mm RMS
    assert rms < 0.5e-3
    assert err.max() < 1.5e-3


@pytest.mark.integration
def test_tracking_error_stays_within_twice_the_ground_truth_run(camera_run, truth_run):
    (proc_c, out_c), (proc_t, out_t) = camera_run, truth_run
    assert proc_c.returncode == 0, proc_c.stderr
    assert proc_t.returncode == 0, proc_t.stderr
    with_camera = json.loads((out_c / 'metrics.json').read_text())['rms_tracking_m']
    on_truth = json.loads((out_t / 'metrics.json').read_text())['rms_tracking_m']
    print(f'tracking error RMS: camera {with_camera * 1e3:.2f} mm, ground truth {on_truth * 1e3:.2f} mm')
    assert with_camera <= 2.0 * on_truth
    # the camera is not free: the estimate is up to 8 ms old and noisy, so the runs differ
    assert with_camera != pytest.approx(on_truth, rel=1e-6)


@pytest.mark.integration
def test_ball_hidden_from_the_camera_is_lost_and_reacquired(tmp_path):
    params = tmp_path / 'hide.yaml'
    params.write_text(
        'sim:\n  ros__parameters:\n    camera.hide_ball: "2.0:2.12"\n'
        '    camera.estimate_timeout: 0.05\n'
        # the controllers wait longer than the simulator: a late input elsewhere (a process descheduled
        # for 50 ms on a loaded machine) is then waited for, not answered with zero torque
        + ''.join(f'{n}:\n  ros__parameters:\n    sync_timeout: 0.3\n' for n in ('controller_x', 'controller_y'))
    )
    proc = subprocess.run(
        [
            str(SIM_SH),
            '--scenario',
            'circle',
            '--controller',
            'aflnn',
            '--duration',
            '4',
            '--seed',
            str(SEED),
            '--camera',
            '--params',
            str(params),
            '--out',
            str(tmp_path),
        ],
        env=graph_env(),
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    vision_log = (tmp_path / 'logs' / 'vision.log').read_text()
    assert 'ball lost' in vision_log and 'ball acquired' in vision_log, vision_log
    missed = int(re.search(r"'estimates_missed': (\d+)", (tmp_path / 'logs' / 'sim.log').read_text()).group(1))
    run = read_bag(tmp_path / 'run.mcap')
    t = run.get('ball/state').t
    # hand count: the last frame seen is j = 239 (1.992 s); coasting for lost_timeout (0.1 s), the
    # frames at 2.092, 2.100, 2.108 and 2.117 s find no ball and no track; 2.125 s re-acquires it
    assert not np.any((t > 2.09) & (t < 2.12))
    assert np.any((t > 2.07) & (t <= 2.09)) and np.isclose(t[t > 2.09].min(), 2.125)
    # the simulator waits for the estimate of each period's last frame: the periods ending at 2.10
    # (frames 2.092, 2.100), 2.11 and 2.12 s go on without one (+ any estimate slower than 0.05 s
    # wall, which a loaded machine makes: no upper bound)
    assert missed >= 3, missed
    stamps, err = _bench().vision_error(run, settle_s=0.2)
    assert np.sqrt(np.mean(err[stamps > 2.5] ** 2)) < 0.5e-3, 'the track is good again after re-acquisition'
    metrics = json.loads((tmp_path / 'metrics.json').read_text())
    assert not metrics['diverged']
    # each of those periods' samples has no new ball state: after the sync timeout the controllers
    # answer it with zero torque (the bag's first command of each stamp, an independent count)
    zero_stamps = {}
    for controller, joint in (('controller_x', 'plate_y'), ('controller_y', 'plate_x')):
        first = first_commands(run, joint)
        zero_stamps[controller] = {t_ms for t_ms, effort in first.items() if effort == 0.0}
    for controller, hit in zero_stamps.items():
        assert {2100, 2110, 2120} <= hit, (controller, sorted(hit))
    # and the summary counts them from the controllers' own exit lines (the real log format); a
    # stall longer than the sync timeout would add an answer to both counts alike
    zero = metrics['zero_torque_answers']
    assert zero == {controller: len(hit) for controller, hit in zero_stamps.items()}, (zero, zero_stamps)
    assert 'answered' in proc.stderr and 'samples with zero torque' in proc.stderr


@pytest.mark.integration
def test_open_loop_camera_tracks_without_steering(tmp_path, truth_run):
    # --camera-open-loop: frames rendered and tracked, the loop on the simulator's ball/state
    out = tmp_path
    proc = _run(out, '--camera-open-loop')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    counts = topic_counts(out / 'run.mcap')
    assert '/ground_truth/ball/state' not in counts
    run = read_bag(out / 'run.mcap')
    assert np.unique(run.get('ball/state').t).size == SAMPLES  # (a re-sent sample repeats its stamp)
    # the simulator waits for each period's estimate (camera.pace_with_vision), steering nothing:
    # one estimate per frame. (Left to lag, the node fell 0.5 s behind the frames and took the
    # joint states of up to 418 frames in 961 late: errors up to 8 mm.)
    assert np.unique(run.get('vision/ball/state').t).size == FRAMES  # (a re-sent frame repeats its stamp)
    assert json.loads((out / 'metrics.json').read_text()).get('truncated') is False
    # the controllers never saw an estimate: the run is the ground-truth run, bit for bit
    proc_t, out_t = truth_run
    assert proc_t.returncode == 0, proc_t.stderr
    metrics = json.loads((out / 'metrics.json').read_text())
    summaries = [
        line
        for run_out in (out, out_t)
        for name in ('controller_x', 'controller_y')
        for line in (run_out / 'logs' / f'{name}.log').read_text().splitlines()
        if 'zero torque' in line or line.startswith(f'{name}: ')
    ]
    assert metrics['rms_tracking_m'] == json.loads((out_t / 'metrics.json').read_text())['rms_tracking_m'], summaries
    _, err = _bench().vision_error(run, 0.2, 'vision/ball/state', 'ball/state')
    # the tracker's accuracy, as in the loop (docs/vision.md: 0.14 mm RMS, max 0.33 mm)
    assert np.sqrt(np.mean(err**2)) < 0.5e-3 and err.max() < 1.5e-3
    assert ' 0 without a current joint state' in (out / 'logs' / 'vision.log').read_text()
