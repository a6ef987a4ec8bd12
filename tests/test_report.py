"""The multi-run report (ballplate_record.report, scripts/analyze.sh) on synthetic bags.

The bags are written with the recorder's own writer from real serialised messages: the ball runs
on a circle of radius R + delta while the reference is the circle of radius R, so every run's
RMS radial error is delta exactly (|p| - R = delta at every sample), whatever else the bag lacks.
"""

from __future__ import annotations

import hashlib
import json
import math
import subprocess
from pathlib import Path

import pytest
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from ballplate_common.interfaces import INTERNALS_NAMES, REFERENCE_NAMES
from ballplate_common.rosutil import ns_to_stamp
from ballplate_record.mcap_rosbag import BagWriter, full_message_definition
from ballplate_record.report import build_report
from ballplate_record.report import main as report_main

REPO = Path(__file__).resolve().parents[1]
R, OMEGA, RATE = 0.06, math.pi, 100  # 2 s period, 100 Hz
ALL = ('ball', 'joints', 'internals')


def write_run(
    path: Path,
    delta: float,
    controller: str,
    duration: float = 4.0,
    topics=ALL,
    ball_type: str = 'nav_msgs/msg/Odometry',
) -> Path:
    bag = BagWriter(path, chunk_size=16 * 1024)  # many chunks: a cut keeps the ones before it
    bag.add_metadata('ballplate', {'scenario': 'circle', 'controller': controller, 'profile': 'paper'})
    channels = {}

    def channel(topic, type_name):
        if topic not in channels:
            channels[topic] = bag.add_topic(topic, type_name, full_message_definition(type_name))
        return channels[topic]

    for k in range(int(duration * RATE) + 1):
        t_ns = k * 10_000_000
        t = t_ns * 1e-9
        c, s = math.cos(OMEGA * t), math.sin(OMEGA * t)
        for axis, values in (
            ('x', [R * OMEGA**n * v for n, v in enumerate([c, -s, -c, s, c])]),
            ('y', [R * OMEGA**n * v for n, v in enumerate([s, c, -s, -c, s])]),
        ):
            ref = JointState(name=list(REFERENCE_NAMES), position=values)
            ref.header.stamp = ns_to_stamp(t_ns)
            bag.write(channel(f'/reference/{axis}', 'sensor_msgs/msg/JointState'), serialize_message(ref), t_ns)
        if 'ball' in topics:
            if ball_type == 'nav_msgs/msg/Odometry':
                odo = Odometry()
                odo.header.stamp = ns_to_stamp(t_ns)
                odo.pose.pose.position.x, odo.pose.pose.position.y = (R + delta) * c, (R + delta) * s
                data = serialize_message(odo)
            else:  # a foreign type on the contract topic
                from geometry_msgs.msg import PointStamped

                data = serialize_message(PointStamped())
            bag.write(channel('/ball/state', ball_type), data, t_ns)
        if 'joints' in topics:
            js = JointState(
                name=['plate_x', 'plate_y'], position=[0.01 * s, -0.01 * c], velocity=[0.0, 0.0], effort=[0.0, 0.0]
            )
            js.header.stamp = ns_to_stamp(t_ns)
            bag.write(channel('/plate/joint_states', 'sensor_msgs/msg/JointState'), serialize_message(js), t_ns)
        if 'internals' in topics:
            nn = 0.0 if controller == 'afl' else 0.01 * s
            for axis in 'xy':
                values = [0.05 + nn, 0.05, nn, 1.0 + t / 10, 1.0, 0.1, float(controller != 'afl')]
                msg = JointState(name=list(INTERNALS_NAMES), position=values)
                msg.header.stamp = ns_to_stamp(t_ns)
                bag.write(
                    channel(f'/controller/{axis}/internals', 'sensor_msgs/msg/JointState'), serialize_message(msg), t_ns
                )
    bag.finish()
    return path


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope='module')
def two_runs(tmp_path_factory):
    d = tmp_path_factory.mktemp('runs')
    return (write_run(d / 'afl.mcap', 0.002, 'afl'), write_run(d / 'aflnn.mcap', 0.001, 'aflnn'))


def test_two_runs_side_by_side(two_runs, tmp_path):
    before = [digest(b) for b in two_runs]
    runs = build_report(list(two_runs), tmp_path)
    assert [r.label for r in runs] == ['afl-paper', 'aflnn-paper']
    assert [r.error for r in runs] == [None, None]
    for r, delta in zip(runs, (0.002, 0.001), strict=True):
        metrics = json.loads((tmp_path / r.label / 'metrics.json').read_text())
        assert metrics['rms_radial_m'] == pytest.approx(delta, abs=1e-9)
        assert metrics['controller'] == r.label.split('-')[0]
    md = (tmp_path / 'report.md').read_text()
    assert '| | afl-paper | aflnn-paper |' in md
    assert '| RMS radial error [mm] | 2 | 1 |' in md
    for name in ('path', 'xy_time', 'error', 'plate_angles', 'torques', 'gains'):
        assert (tmp_path / f'{name}.png').stat().st_size > 1000, name
        assert f'({name}.png)' in md
    assert '(NN inactive)' not in md  # a title in the figure, not the table
    assert [digest(b) for b in two_runs] == before  # analysis never modifies a bag


def test_hardware_like_bag_without_internals_skips_those_figures(tmp_path):
    bag = write_run(tmp_path / 'hw.mcap', 0.003, 'aflnn', topics=('ball', 'joints'))
    runs = build_report([bag], tmp_path / 'out')
    md = (tmp_path / 'out' / 'report.md').read_text()
    assert runs[0].error is None
    assert 'torques.png, gains.png skipped: no run has controller/<axis>/internals' in md
    assert not (tmp_path / 'out' / 'torques.png').exists()
    assert (tmp_path / 'out' / 'plate_angles.png').exists()
    assert 'no messages on plate/joint_states' not in md
    assert 'controller/x/internals' in md  # named among the missing topics


def test_camera_only_bag_skips_plate_angles(tmp_path):
    bag = write_run(tmp_path / 'cam.mcap', 0.003, 'afl', topics=('ball',))
    build_report([bag], tmp_path / 'out')
    md = (tmp_path / 'out' / 'report.md').read_text()
    assert 'plate_angles.png skipped: no run has plate/joint_states' in md
    assert (tmp_path / 'out' / 'path.png').exists()


def test_truncated_bag_is_analysed_as_far_as_it_goes(tmp_path):
    full = write_run(tmp_path / 'full.mcap', 0.002, 'afl', duration=6.0)
    cut = tmp_path / 'cut.mcap'
    data = full.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.4)])
    runs = build_report([cut], tmp_path / 'out')
    assert runs[0].error is None
    assert runs[0].metrics['truncated'] is True
    assert 0.5 < runs[0].metrics['duration_s'] < 5.5
    md = (tmp_path / 'out' / 'report.md').read_text()
    assert 'truncated (no footer)' in md and '| truncated | true |' in md


def test_bad_bags_are_named_and_the_good_ones_still_reported(two_runs, tmp_path, capsys):
    foreign = write_run(tmp_path / 'foreign.mcap', 0.002, 'afl', ball_type='geometry_msgs/msg/PointStamped')
    not_mcap = tmp_path / 'notes.mcap'
    not_mcap.write_text('not a bag')
    empty = tmp_path / 'empty.mcap'
    write_run(empty, 0.002, 'afl', topics=())
    bags = [two_runs[0], foreign, not_mcap, empty, tmp_path / 'missing.mcap']
    before = {b: digest(b) for b in bags if b.exists()}
    code = report_main([str(b) for b in bags] + ['--out', str(tmp_path / 'out'), '--no-run-figures'])
    err = capsys.readouterr().err
    assert code == 1
    assert '/ball/state: type geometry_msgs/msg/PointStamped, expected nav_msgs/msg/Odometry' in err
    assert 'not an MCAP file' in err
    assert 'fewer than 2 samples on ball/state' in err and 'no messages on ball/state' in err
    assert 'missing.mcap: no such file' in err
    md = (tmp_path / 'out' / 'report.md').read_text()
    assert '## Not analysed' in md and md.count('\n- `') == 4
    assert '| | afl-paper-1 |' in md
    assert {b: digest(b) for b in before} == before


def test_analyze_sh_runs_the_report(two_runs, tmp_path):
    sh = REPO / 'scripts' / 'analyze.sh'
    dry = subprocess.run(
        [str(sh), *map(str, two_runs), '--out', str(tmp_path), '--dry-run'], capture_output=True, text=True, timeout=30
    )
    assert dry.returncode == 0 and 'ballplate_record.report' in dry.stdout
    assert not (tmp_path / 'report.md').exists()
    proc = subprocess.run(
        [str(sh), *map(str, two_runs), '--out', str(tmp_path), '--labels', 'A', 'B', '--no-run-figures'],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / 'A' / 'metrics.json').is_file() and (tmp_path / 'B' / 'metrics.json').is_file()
    assert '| | A | B |' in (tmp_path / 'report.md').read_text()
    bad = subprocess.run([str(sh), str(tmp_path / 'nope.mcap')], capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "bag '" in bad.stderr
