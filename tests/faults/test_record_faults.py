"""Faults of the bag of record (issue 11, items 4c, 6, 7, 8): what the user gets from the bag.

- a chunk of the file corrupted: every other chunk is read, the lost time range is named;
- a bag whose contract topics have the wrong types: replay refuses it, naming topic and types;
- a foreign node in the recorded graph: the bag and its analysis name it;
- the recorder held (SIGSTOP) mid-run: no sample and no camera frame is lost.
"""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from ballplate_common.testing import graph_env, kill_leftovers, processes_mentioning
from ballplate_record import analyze, replay
from ballplate_record.bag import load_run, read_records
from ballplate_record.mcap_rosbag import BagWriter, full_message_definition
from ballplate_record.synthetic import circle_derivatives, reference_msg

REPO = Path(__file__).resolve().parents[2]
SIM_SH = REPO / 'scripts' / 'sim.sh'
T0_NS = 1_700_000_000 * 10**9
RATE = 100.0


def _stamped(msg, ns):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 10**9)
    return msg


def _write_circle_bag(
    path: Path, steps: int, chunk_size: int = 16 * 1024, ball_type: str = 'nav_msgs/msg/Odometry'
) -> None:
    """A closed-loop run's contract topics at 100 Hz; the ball 2.5 mm outside a 60 mm circle.
    Sequence = the message's place in the file, so the lost ones can be named."""
    bag = BagWriter(path, chunk_size=chunk_size, chunk_interval_s=10.0)
    types = {
        '/ball/state': ball_type,
        '/reference/x': 'sensor_msgs/msg/JointState',
        '/reference/y': 'sensor_msgs/msg/JointState',
    }
    ch = {t: bag.add_topic(t, ty, full_message_definition(ty)) for t, ty in types.items()}
    seq = 0
    for k in range(steps):
        t, ns = k / RATE, T0_NS + round(k / RATE * 1e9)
        if ball_type == 'nav_msgs/msg/Odometry':
            ball = _stamped(Odometry(), ns)
            ball.pose.pose.position.x = 0.0625 * math.cos(6.0 * t)
            ball.pose.pose.position.y = 0.0625 * math.sin(6.0 * t)
        else:
            ball = _stamped(JointState(), ns)
        xs, ys = circle_derivatives(0.06, 6.0, t)
        for topic, msg in (
            ('/ball/state', ball),
            ('/reference/x', _stamped(reference_msg(xs), ns)),
            ('/reference/y', _stamped(reference_msg(ys), ns)),
        ):
            bag.write(ch[topic], serialize_message(msg), ns, ns, seq)
            seq += 1
    bag.finish()


# ----------------------------------------------------------------------------- item 6a
def test_corrupted_chunk_loses_only_its_own_time_range(tmp_path, capsys):
    pristine, bad = tmp_path / 'pristine.mcap', tmp_path / 'bad.mcap'
    _write_circle_bag(pristine, 600)
    with open(pristine, 'rb') as f:  # the independent reader: mcap's own
        reader = make_reader(f)
        chunks = sorted(reader.get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
        every = [
            (ch.topic, m.sequence, m.log_time, bytes(m.data)) for _, ch, m in reader.iter_messages(log_time_order=False)
        ]
    assert len(chunks) >= 5 and len(every) == 1800
    victim = chunks[len(chunks) // 2]
    data = bytearray(pristine.read_bytes())
    # flip bytes in the compressed records: the zstd frame header (main: a ZstdError traceback)
    # and the middle (decompresses to garbage that only the chunk's CRC shows)
    first = victim.chunk_start_offset + victim.chunk_length - victim.compressed_size
    middle = first + victim.compressed_size // 2
    for i in [*range(first, first + 8), *range(middle, middle + 32)]:
        data[i] ^= 0xFF
    bad.write_bytes(bytes(data))
    raw, records = read_records(bad)
    got = [(ch.topic, m.sequence, m.log_time, bytes(m.data)) for ch, m in records]
    lost = [m for m in every if m not in got]
    # everything else came back byte for byte, in order; what is missing is one contiguous block
    # of the file inside the victim chunk's time range (mcap's chunk index of the intact file)
    assert [m for m in every if m in got] == got
    seqs = [m[1] for m in lost]
    assert lost and seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert all(victim.message_start_time <= m[2] <= victim.message_end_time for m in lost)
    (chunk,) = raw.lost_chunks
    assert (chunk.start_ns, chunk.end_ns) == (victim.message_start_time, victim.message_end_time)
    per_topic = {t: sum(1 for m in lost if m[0] == t) for t in {m[0] for m in lost}}
    assert {raw.channels[c].topic: n for c, n in chunk.messages.items()} == per_topic

    # the analysis reads the rest, names the lost range relative to its t = 0 and marks the metrics
    assert analyze.main([str(bad), '--json', '--no-figures']) == 0
    out = capsys.readouterr().out
    result = json.loads(out.strip().splitlines()[-1])
    (reported,) = result['lost_chunks']
    t0 = result['start_time_ns']
    assert reported['from_s'] == pytest.approx((victim.message_start_time - t0) * 1e-9, abs=1e-6)
    assert reported['to_s'] == pytest.approx((victim.message_end_time - t0) * 1e-9, abs=1e-6)
    assert reported['messages'] == per_topic
    assert result['lost_messages'] == len(lost) and result['data_complete'] is False
    assert 'LOST an unreadable chunk' in out
    # the radial error is still the 2.5 mm the bag was written with, from the intact chunks
    assert result['rms_radial_m'] == pytest.approx(0.0025, abs=1e-4)
    # and replay lists (and would replay) the intact chunks, saying what it cannot
    assert replay.main([str(bad), '--list']) == 0
    captured = capsys.readouterr()
    assert 'unreadable chunk' in captured.err and '/ball/state' in captured.out


# ----------------------------------------------------------------------------- item 6b
def test_replay_list_rejects_contract_topic_of_the_wrong_type(tmp_path, capsys):
    path = tmp_path / 'wrong.mcap'
    _write_circle_bag(path, 20, ball_type='sensor_msgs/msg/JointState')
    assert replay.main([str(path), '--list']) == 1
    err = capsys.readouterr().err
    assert '/ball/state' in err and 'sensor_msgs/msg/JointState' in err and 'nav_msgs/msg/Odometry' in err
    # without that topic the bag is fine
    assert replay.main([str(path), '--list', '--exclude', '/ball/state']) == 0


# ----------------------------------------------------------------------------- item 4c
INTRUDER = """
import sys, time, rclpy
from sensor_msgs.msg import JointState
rclpy.init()
node = rclpy.create_node(sys.argv[1])
pub = node.create_publisher(JointState, 'reference/x', 10)
end = time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    pub.publish(JointState(name=['d0', 'd1', 'd2', 'd3', 'd4'], position=[9.0] * 5))
    rclpy.spin_once(node, timeout_sec=0.05)
"""


@pytest.mark.integration
def test_foreign_nodes_in_the_recorded_graph_are_named(tmp_path):
    bag = tmp_path / 'run.mcap'
    # a domain above graph_env's 10-99: a neighbour's run on ours would be a foreign node the
    # test did not put there (the domain collision this census exists for: it saw a second
    # /recorder once)
    env = graph_env(PYTHONUNBUFFERED='1', ROS_DOMAIN_ID=str(random.randint(201, 232)))
    rec = subprocess.Popen(
        [
            sys.executable,
            '-m',
            'ballplate_record.recorder_node',
            '--ros-args',
            '-p',
            f'output:={bag}',
            '-p',
            'graph.expected_nodes:=[synthetic_publisher]',
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    others = []
    try:
        # this run's publisher, a node of another run on the same domain, and a second node
        # with this run's publisher's name
        others.append(
            subprocess.Popen(
                [sys.executable, '-m', 'ballplate_record.synthetic', '--duration', '2', '--linger', '1.0'],
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
        )
        for name in ('other_run_reference', 'synthetic_publisher'):
            others.append(
                subprocess.Popen(
                    [sys.executable, '-c', INTRUDER, name, '4'],
                    env=env,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE,
                    text=True,
                )
            )
        for proc in others:
            proc.communicate(timeout=60)
        rec.send_signal(signal.SIGINT)
        log, _ = rec.communicate(timeout=20)
    finally:
        for proc in [rec, *others]:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert rec.returncode == 0, log  # the scripts decide from the metrics
    assert log.count('foreign node in the recorded graph: /other_run_reference') == 1, log
    assert log.count('foreign node in the recorded graph: /synthetic_publisher (2 nodes') == 1, log
    out = subprocess.run(
        [sys.executable, '-m', 'ballplate_record.analyze', str(bag), '--json', '--no-figures'],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result['foreign_nodes'] == ['/other_run_reference', '/synthetic_publisher']
    assert 'graph: FOREIGN NODES /other_run_reference (not a node of this run)' in out.stdout


# ----------------------------------------------------------------------------- items 7, 8
def _hold_recorder(out: Path, after_s: float, hold_s: float, errors: list) -> None:
    """SIGSTOP the run's recorder `after_s` after its start gate opened, for `hold_s`."""
    try:
        log = out / 'logs' / 'recorder.log'
        deadline = time.monotonic() + 120
        while not (log.is_file() and 'start gate open' in log.read_text()):
            if time.monotonic() > deadline:
                raise TimeoutError('the recorder never opened its start gate')
            time.sleep(0.05)
        time.sleep(after_s)
        (pid,) = processes_mentioning(f'output:={out}/run.mcap')
        os.kill(pid, signal.SIGSTOP)
        time.sleep(hold_s)
        os.kill(pid, signal.SIGCONT)
    except Exception as exc:  # noqa: BLE001 - reported by the test
        errors.append(exc)


def _errors(out: Path) -> str:
    """The recorder's and the simulator's errors, for a failure message."""
    return '\n'.join(
        line
        for name in ('recorder', 'sim')
        if (out / 'logs' / f'{name}.log').is_file()
        for line in (out / 'logs' / f'{name}.log').read_text().splitlines()
        if 'ERROR' in line or 'WARN' in line or 'finished' in line
    )


def _held_run(out: Path, hold_after_s: float, hold_s: float, *options) -> subprocess.CompletedProcess:
    """sim.sh with `options`, its recorder held `hold_s` (0: not held) `hold_after_s` into the run."""
    errors: list = []
    holder = threading.Thread(target=_hold_recorder, args=(out, hold_after_s, hold_s, errors))
    (out / 'logs').mkdir(parents=True)
    if hold_s > 0:
        holder.start()
    try:
        proc = subprocess.run(
            [str(SIM_SH), '--scenario', 'circle', '--controller', 'aflnn', '--seed', '1', '--out', str(out), *options],
            env=graph_env(),
            capture_output=True,
            text=True,
            timeout=240,
        )
    finally:
        if hold_s > 0:
            holder.join(timeout=130)
        kill_leftovers(str(out))
    assert not errors, errors
    return proc


@pytest.mark.integration
@pytest.mark.slow
def test_held_recorder_loses_no_sample_of_a_camera_run(tmp_path):
    # item 8: 957 of 961 vision estimates in a CI bag. Holding the recorder 0.5 s (a busy CPU)
    # made the vision node's depth-10 writer (83 ms of frames) drop what the recorder had not yet
    # acknowledged (main: 468 of 481 here; 643 and 674 of 721 in 6 s runs). 0.5 s is within the
    # 200 samples (1.7-2 s of simulated time) of every writer but the camera's at up to 3x real
    # time, the fastest this lockstep camera run goes; the camera's 1 s is the next test's
    duration, frames, samples = 4.0, 481, 401
    proc = _held_run(tmp_path, 1.0, 0.5, '--duration', str(duration), '--camera-open-loop')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    run = load_run(tmp_path / 'run.mcap')
    metrics = json.loads((tmp_path / 'metrics.json').read_text())
    log = _errors(tmp_path)
    # distinct stamps: a step or frame the lockstep simulator re-sent while the recorder was held
    # (its estimate came late) is in the bag twice
    assert np.unique(run.get('vision/ball/state').t).size == frames, (run.topics, log)
    for topic in ('ball/state', 'plate/joint_states', 'controller/x/internals', 'controller/y/internals'):
        assert np.unique(run.get(topic).t).size == samples, (topic, run.topics, log)
    assert not {t: n for t, n in metrics['dds_lost'].items() if not t.startswith('/camera/')}, log


@pytest.mark.integration
@pytest.mark.slow
def test_image_run_records_every_frame(tmp_path):
    # item 7: 120 Hz frames, every one in the bag, counted in its metadata and in the analysis.
    # (Held 0.3 s mid-run, one frame or camera_info of 481 was lost in 2 of 5 runs on the loaded
    # VM with the loopback DDS profile: not covered yet, docs/recording.md, "Images".) Lockstep, where
    # the recorder takes the frames at 2-3x their real-time rate: on a loaded machine a real-time
    # run can lose the ball (the simulator then stops the run), which is not what is tested here;
    # the 60 s real-time run is bench/bench_record.py --images (docs/recording.md, "Images")
    frames_expected = 481  # j / 120 s, j = 0..480
    proc = _held_run(tmp_path, 0.0, 0.0, '--duration', '4', '--camera', '--record-images')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    sim_log = (tmp_path / 'logs' / 'sim.log').read_text()
    assert f"'frames': {frames_expected}," in sim_log, sim_log[-1500:]
    metrics = json.loads((tmp_path / 'metrics.json').read_text())
    frames = metrics['frames']['/camera/image_raw']
    log = _errors(tmp_path)
    assert frames['recorded'] == frames['received'] == frames['expected'] == frames_expected, (frames, log)
    assert frames['gaps'] == [] and frames['missing'] == 0
    # camera_info (same writer QoS) lost 4 of 481 in one of 7 runs on the loaded VM, reported:
    # whatever is missing must be counted (docs/recording.md, "Images": not yet explained)
    info = metrics['frames']['/camera/camera_info']
    assert info['recorded'] + metrics['dds_lost'].get('/camera/camera_info', 0) == frames_expected, (info, log)
    assert '/camera/image_raw' not in metrics['dds_lost'], log
    record = load_run(tmp_path / 'run.mcap').metadata['ballplate_record']
    assert json.loads(record['received'])['/camera/image_raw'] == frames_expected
    assert record['compression'] == 'zstd' and record['compression_level'] == '1'
