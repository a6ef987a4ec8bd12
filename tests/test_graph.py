"""The node graph as a user runs it: scripts/sim.sh, real processes, real DDS on loopback."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ballplate_common.testing import graph_env, kill_leftovers, processes_mentioning

REPO = Path(__file__).resolve().parents[1]
SIM_SH = REPO / 'scripts' / 'sim.sh'
HW_SH = REPO / 'scripts' / 'hw.sh'
pytestmark = pytest.mark.integration


def read_bag(path: Path):
    from ballplate_record.bag import load_run

    return load_run(path)


def first_commands(run, joint: str) -> dict[int, float]:
    """A recorded run's effort command for `joint` at each sample, by stamp in ms: the first one
    of each stamp (a re-sent sample is answered again, and a controller's exit leaves a 0 behind)."""
    commands = run.get(f'plate/effort_command:{joint}')
    first: dict[int, float] = {}
    for t_ms, effort in zip(np.round(commands.t * 1e3).astype(int), commands['effort'], strict=True):
        first.setdefault(int(t_ms), float(effort))
    return first


def topic_counts(path: Path) -> dict:
    from mcap.reader import make_reader

    with open(path, 'rb') as stream:
        summary = make_reader(stream).get_summary()
    return {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}


@pytest.fixture(scope='module')
def lockstep_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('stabilize_afl')
    proc = subprocess.run(
        [
            str(SIM_SH),
            '--scenario',
            'stabilize',
            '--controller',
            'aflnn',
            '--duration',
            '3',
            '--seed',
            '3',
            '--out',
            str(out),
        ],
        env=graph_env(),
        capture_output=True,
        text=True,
        timeout=180,
    )
    return proc, out


def test_lockstep_run_records_every_topic(lockstep_run):
    proc, out = lockstep_run
    assert proc.returncode == 0, proc.stdout + proc.stderr
    counts = topic_counts(out / 'run.mcap')
    steps = 300  # 3 s at the 10 ms control period
    # every sample k = 0..300 (more if one was re-sent while the machine was busy: the
    # simulator repeats an unanswered sample after resend_period) and its answers
    assert counts['/plate/joint_states'] >= steps + 1
    assert counts['/ball/state'] >= steps + 1
    assert counts['/clock'] >= steps + 1
    assert counts['/plate/effort_command'] >= 2 * steps
    for axis in ('x', 'y'):
        assert counts[f'/reference/{axis}'] >= steps
        assert counts[f'/controller/{axis}/internals'] >= steps
    # the ideal profile's ball/state is the truth: no duplicate ground-truth stream
    assert '/ground_truth/ball/state' not in counts
    assert (out / 'metrics.json').is_file()
    assert list(out.glob('*.png')), 'the analysis wrote no figures'


def test_lockstep_metrics_equal_the_headless_runner(lockstep_run):
    proc, out = lockstep_run
    assert proc.returncode == 0, proc.stderr
    graph = json.loads((out / 'metrics.json').read_text())
    headless = subprocess.run(
        [
            sys.executable,
            '-m',
            'ballplate_bringup.experiment',
            'stabilize',
            '--controller',
            'aflnn',
            '--duration',
            '3',
            '--seed',
            '3',
            '--json',
            '--quiet',
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert headless.returncode == 0, headless.stderr
    ref = json.loads(headless.stdout.strip().splitlines()[-1])
    for key in ('steady_state_error_m', 'rms_tracking_m'):
        assert graph[key] == pytest.approx(ref[key], rel=0.01), key
    for a, b in zip(graph['final_position_m'], ref['final_position_m'], strict=True):
        assert a == pytest.approx(b, rel=0.01, abs=1e-5)


def test_a_square_of_the_options_is_what_the_graph_follows(tmp_path):
    """--side/--period reach the reference node: the recorded reference is that square, and the
    run is judged as a generic path."""
    from ballplate_record.bag import TOPIC_REFERENCE

    argv = ['--scenario', 'square', '--side', '0.1', '--period', '4', '--controller', 'afl', '--duration', '2']
    proc = subprocess.run(
        [str(SIM_SH), *argv, '--out', str(tmp_path)],
        env=graph_env(),
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    metrics = json.loads((tmp_path / 'metrics.json').read_text())
    assert (metrics['scenario'], metrics['kind'], metrics['rms_radial_m']) == ('square', 'trajectory', None)
    x_d = read_bag(tmp_path / 'run.mcap').get(TOPIC_REFERENCE['x'])['derivatives'][:, 0]
    # a 0.1 m side: x from +0.05 m (t = 0) to -0.05 m (t = 1 s, a quarter of the 4 s round)
    assert (x_d.max(), x_d.min()) == pytest.approx((0.05, -0.05), abs=1e-12)


def test_killed_controller_is_reported_and_the_script_cleans_up(tmp_path):
    params = tmp_path / 'fast_timeout.yaml'
    params.write_text('sim:\n  ros__parameters:\n    command_timeout: 1.0\n')
    proc = subprocess.Popen(
        [
            str(SIM_SH),
            '--scenario',
            'circle',
            '--controller',
            'afl',
            '--duration',
            '60',
            '--params',
            str(params),
            '--out',
            str(tmp_path),
        ],
        env=graph_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        victim = []
        while time.monotonic() < deadline and not victim:
            time.sleep(0.5)
            log = tmp_path / 'logs' / 'sim.log'
            if log.exists() and 'starting lockstep' in log.read_text():
                victim = [
                    p
                    for p in processes_mentioning('__node:=controller_y')
                    if str(params) in Path(f'/proc/{p}/cmdline').read_bytes().decode(errors='replace')
                ]
        assert victim, 'the run did not start'
        time.sleep(1.0)
        for pid in victim:
            os.kill(pid, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            kill_leftovers(str(tmp_path))
    # the run stops at once, naming the node (before, the simulator waited command_timeout for
    # its command and then stopped with 'no command for plate_x')
    assert proc.returncode == 1
    assert 'controller_y exited during the run (code 137, killed by SIGKILL)' in stderr, stderr
    time.sleep(0.5)
    assert processes_mentioning(str(tmp_path)) == []


def test_realtime_run_holds_the_ball_and_reports_latency(tmp_path):
    report = tmp_path / 'latency.json'
    params = tmp_path / 'latency.yaml'
    params.write_text(f'sim:\n  ros__parameters:\n    latency_report: {report}\n')
    proc = subprocess.run(
        [
            str(SIM_SH),
            '--scenario',
            'stabilize',
            '--controller',
            'aflnn',
            '--realtime',
            '--duration',
            '4',
            '--params',
            str(params),
            '--out',
            str(tmp_path / 'run'),
        ],
        env=graph_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    metrics = json.loads((tmp_path / 'run' / 'metrics.json').read_text())
    assert metrics['diverged'] is False
    # the paper's 0.001 m is for a settled ball; 4 s of wall-clock control gets within 5 mm
    assert metrics['max_error_m'] < 0.15 and abs(metrics['final_position_m'][0] - 0.1) < 5e-3
    # the recorder's start gate opened on the writers it heard, not on its timeout (real time has
    # no /clock: a gate waiting for one held every real-time run back 20 s)
    recorder_log = (tmp_path / 'run' / 'logs' / 'recorder.log').read_text()
    assert 'start gate open after' in recorder_log and ' s without: ' not in recorder_log, recorder_log
    latency = json.loads(report.read_text())
    assert latency['samples'] >= 2 * 300  # both joints, ~100 Hz for ~4 s
    assert 0.0 < latency['p50_ms'] < latency['max_ms']


# ----------------------------------------------------------------------------- --dry-run
def dry_run(script: Path, *args, out: Path) -> list:
    proc = subprocess.run(
        [str(script), *args, '--out', str(out), '--dry-run'],
        env=graph_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout.splitlines()


def launcher(line: str, pkg: str, exe: str, dds_profile: str = '') -> str:
    """The executable part of a dry-run line, checked: `ros2 run PKG EXE` where the ROS CLI
    exists, else the file it resolves (install/PKG/lib/PKG/EXE); a real-time loop's node first
    gets its DDS profile (`env FASTRTPS_DEFAULT_PROFILES_FILE=.../config/PROFILE`)."""
    head = line.split(' --ros-args ', 1)[0]
    command = head
    if dds_profile:
        prefix = 'env FASTRTPS_DEFAULT_PROFILES_FILE='
        assert head.startswith(prefix), line
        profile, command = head[len(prefix) :].split(' ', 1)
        assert Path(profile).name == dds_profile and Path(profile).is_file(), line
    assert command == f'ros2 run {pkg} {exe}' or command.endswith(f'/install/{pkg}/lib/{pkg}/{exe}'), line
    return head


def assert_dry_run_is_the_table(lines: list, graph):
    from ballplate_bringup.graphs import dds_profile

    assert len(lines) == len(graph.nodes), lines
    for line, node in zip(lines, graph.nodes, strict=True):
        head = launcher(line, node.package, node.executable, dds_profile(node))
        assert line == ' '.join([head] + graph.argv(node)), node.name


@pytest.mark.parametrize(
    'args, kw',
    [
        (
            ['--scenario', 'stabilize', '--duration', '3', '--seed', '3'],
            dict(scenario='stabilize', duration='3', seed=3),
        ),
        (
            ['--realtime', '--controller', 'afl', '--profile', 'hardware'],
            dict(realtime=True, controller='afl', profile='hardware'),
        ),
        (['--camera'], dict(camera='loop')),
        (
            ['--scenario', 'figure8', '--size', '0.05', '--omega', '1.5'],
            dict(scenario='figure8', trajectory={'size': 0.05, 'omega': 1.5}),
        ),
        (['--camera-open-loop', '--realtime'], dict(camera='open-loop', realtime=True)),
        (['--camera-open-loop', '--record-images'], dict(camera='open-loop', record_images=True)),
    ],
)
def test_dry_run_prints_the_graph_description(tmp_path, args, kw):
    from ballplate_bringup.graphs import sim_graph

    out = tmp_path / 'a run'  # a space: the words must survive as they are
    assert_dry_run_is_the_table(dry_run(SIM_SH, *args, out=out), sim_graph(str(out), **kw))
    assert (out / 'logs').is_dir() and not (out / 'run.mcap').exists()


@pytest.mark.parametrize('script', [SIM_SH, HW_SH], ids=['sim.sh', 'hw.sh'])
def test_a_dry_run_keeps_the_run_already_in_its_directory(tmp_path, script):
    # it removed the bag (and hw.sh the metrics) before printing the command lines
    out = tmp_path / 'run'
    (out / 'logs').mkdir(parents=True)
    kept = {name: f'{name} of an earlier run' for name in ('run.mcap', 'metrics.json', 'logs/pids')}
    for name, text in kept.items():
        (out / name).write_text(text)
    dry_run(script, *(['--emulated'] if script == HW_SH else []), out=out)
    assert {name: (out / name).read_text() for name in kept} == kept


def test_dry_run_of_the_lockstep_graph_is_what_sim_sh_always_started(tmp_path):
    """The command lines sim.sh typed before the graph descriptions (a7c0d4e), the recorder's gate
    now derived: the same topics and the simulator's truth."""
    from ballplate_bringup.graphs import SIM_WAIT_LISTS

    lines = dry_run(SIM_SH, '--scenario', 'stabilize', '--duration', '3', out=tmp_path)
    tails = [line.split(' --ros-args ', 1)[1] for line in lines]
    # the simulator's start condition: sim.sh's readers=3, or the same graph as lists (the readers
    # of /clock: reference, controllers, recorder)
    wait = (
        (
            '-p wait_for.readers:=["/clock:4","plate/joint_states:3","ball/state:3","ground_truth/ball/state:1"] '
            '-p wait_for.writers:=["plate/effort_command:2"]'
        )
        if SIM_WAIT_LISTS
        else '-p wait_for_subscribers:=3'
    )
    assert tails[1:] == [
        '-p use_sim_time:=true -p scenario:=stabilize',
        "-p use_sim_time:=true -r __node:=controller_x -p axis:='x' -p mode:=aflnn -p seed:=0",
        "-p use_sim_time:=true -r __node:=controller_y -p axis:='y' -p mode:=aflnn -p seed:=0",
        '-p use_sim_time:=true -p use_sim_time:=false -p profile:=paper -p duration:=3.0 -p seed:=0 '
        f'{wait} -p time_mode:=lockstep',
    ]
    assert tails[0] == (
        f'-p use_sim_time:=true -p output:={tmp_path}/run.mcap '
        '-p run_metadata:=[scenario=stabilize,controller=aflnn,profile=ideal,seed=0] '
        '-p start_gate.topic:=/plate/joint_states -p start_gate.after:=[/clock,/plate/effort_command,/ball/state,'
        '/ground_truth/ball/state,/reference/x,/reference/y,/controller/x/internals,/controller/y/internals] '
        '-p graph.expected_nodes:=[recorder,reference,controller_x,controller_y,sim]'
    )


@pytest.mark.parametrize(
    'args, message',
    [
        (
            ['--scenario', 'spiral'],
            "sim.sh: error: unknown scenario 'spiral' "
            '(stabilize, circle, circle-slow, figure8, square, wander, excite)',
        ),
        (
            ['--scenario', 'figure8', '--radius', '0.05'],
            'sim.sh: error: scenario figure8 has no trajectory parameter --radius; its parameters: --size, --omega',
        ),
        (
            ['--scenario', 'square', '--side', '0.4'],
            'sim.sh: error: square trajectory with side=0.4 reaches (|x|, |y|) = (0.2, 0.2) m, '
            'beyond the plate half-width 0.15 m',
        ),
        (['--controller', 'pid'], "sim.sh: error: unknown controller 'pid' (afl, aflnn, adaptive)"),
        (['--profile', 'real'], "sim.sh: error: unknown profile 'real' (ideal, hardware)"),
        (['--record-images'], 'sim.sh: error: --record-images needs --camera'),
    ],
)
def test_bad_choices_are_refused_before_anything(tmp_path, args, message):
    proc = subprocess.run(
        [str(SIM_SH), *args, '--out', str(tmp_path / 'run')],
        env=graph_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert (proc.returncode, proc.stderr.strip()) == (2, message)
    assert not (tmp_path / 'run').exists()
