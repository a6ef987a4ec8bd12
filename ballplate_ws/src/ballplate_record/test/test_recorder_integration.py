"""The recorder node against a publisher process over real DDS on loopback (seconds each)."""

import json
import random
import signal
import subprocess
import sys
import time
from collections import Counter

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from ballplate_common.testing import loopback_env
from ballplate_record import analyze
from ballplate_record.bag import load_run, read_records
from ballplate_record.synthetic import COUNT_TOPICS

pytestmark = pytest.mark.integration


def ros_env():
    env = loopback_env()
    env['ROS_DOMAIN_ID'] = str(random.randint(100, 200))  # never a neighbour's domain
    env['PYTHONUNBUFFERED'] = '1'
    return env


class Procs:
    """Children started by a test; every one is stopped (by its pid) when the test ends."""

    def __init__(self):
        self.env = ros_env()
        self.children = []

    def recorder(self, output, *params):
        args = [sys.executable, '-m', 'ballplate_record.recorder_node', '--ros-args', '-p', f'output:={output}']
        for p in params:
            args += ['-p', p]
        return self._start(args)

    def publisher(self, *args):
        return self._start([sys.executable, '-m', 'ballplate_record.synthetic', *args])

    def _start(self, args):
        proc = subprocess.Popen(args, env=self.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.children.append(proc)
        return proc

    def close(self):
        for proc in self.children:
            if proc.poll() is None:
                proc.kill()
            proc.communicate(timeout=10)


@pytest.fixture
def procs():
    p = Procs()
    yield p
    p.close()


def published_counts(pub, timeout=60):
    out, err = pub.communicate(timeout=timeout)
    lines = [json.loads(line) for line in out.splitlines() if line.startswith('{')]
    assert pub.returncode == 0 and lines and 'error' not in lines[-1], (out, err)
    return lines[-1]


def stop(proc, sig, timeout=15):
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, err


def test_counts_schemas_metadata_and_sigterm(procs, tmp_path):
    bag = tmp_path / 'count.mcap'
    rec = procs.recorder(bag, 'run_metadata:=[scenario=circle, controller=afl]')
    counts = published_counts(procs.publisher('--mode', 'count', '--rate', '1000', '--duration', '3', '--linger', '1'))
    code, err = stop(rec, signal.SIGTERM)
    assert code == 0, err
    assert counts == {topic: 3000 for topic in COUNT_TOPICS}

    reader = make_reader(open(bag, 'rb'))
    summary = reader.get_summary()  # SIGTERM finished the file: summary present
    assert summary is not None and summary.chunk_indexes
    recorded = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
    assert recorded == {'/' + topic: 3000 for topic in COUNT_TOPICS}
    for schema in summary.schemas.values():
        assert schema.encoding == 'ros2msg' and '/msg/' in schema.name
    odom = next(s for s in summary.schemas.values() if s.name == 'nav_msgs/msg/Odometry')
    assert b'MSG: geometry_msgs/Pose\n' in odom.data and b'MSG: std_msgs/Header\n' in odom.data
    for channel in summary.channels.values():
        assert channel.message_encoding == 'cdr'
        assert 'reliability:' in channel.metadata['offered_qos_profiles']
        assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
    best_effort = next(c for c in summary.channels.values() if c.topic == '/count/best_effort')
    assert 'reliability: best_effort' in best_effort.metadata['offered_qos_profiles']
    meta = {m.name: m.metadata for m in make_reader(open(bag, 'rb')).iter_metadata()}
    assert meta['ballplate'] == {'scenario': 'circle', 'controller': 'afl'}
    assert 'ros_distro:' in meta['rosbag2']['serialized_metadata']
    # every message decodes with its schema, in order, with nothing missing
    seen = Counter()
    factory = DecoderFactory()
    for schema, channel, message in make_reader(open(bag, 'rb')).iter_messages():
        decoded = factory.decoder_for(channel.message_encoding, schema)(message.data)
        if channel.topic == '/count/odometry':
            assert decoded.pose.pose.position.z == seen[channel.topic]  # publish order kept
        assert message.publish_time == (decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec)
        assert message.log_time >= message.publish_time
        seen[channel.topic] += 1
    assert sum(seen.values()) == 9000


def test_sigkill_loses_at_most_the_last_second(procs, tmp_path):
    bag = tmp_path / 'killed.mcap'
    rec = procs.recorder(bag)
    pub = procs.publisher('--mode', 'count', '--rate', '1000', '--duration', '10', '--linger', '0')
    started = json.loads(pub.stdout.readline())
    assert 'started_ns' in started
    time.sleep(3.0)
    kill_ns = time.time_ns()
    rec.send_signal(signal.SIGKILL)
    rec.communicate(timeout=10)
    raw, messages = read_records(bag)
    assert raw.truncated
    by_topic, index = {}, {}
    factory = DecoderFactory()
    for channel, message in messages:
        by_topic.setdefault(channel.topic, []).append(message)
        decoded = factory.decoder_for(channel.message_encoding, raw.schemas[channel.schema_id])(message.data)
        # each message carries its publish index (odometry z, joint position[0])
        index.setdefault(channel.topic, []).append(
            int(decoded.pose.pose.position.z if channel.topic == '/count/odometry' else decoded.position[0])
        )
    assert set(by_topic) == {'/' + t for t in COUNT_TOPICS}
    for topic, msgs in by_topic.items():
        seqs = index[topic]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), f'{topic}: a gap'
        newest = max(m.log_time for m in msgs)
        assert newest >= kill_ns - 10**9, f'{topic}: lost {(kill_ns - newest) / 1e9:.2f} s'
        assert len(msgs) >= 1500  # ~3 s at 1 kHz minus the last second at most


def test_recorded_run_analysis_matches_hand_computation(procs, tmp_path):
    bag = tmp_path / 'run.mcap'
    rec = procs.recorder(bag, 'run_metadata:=[scenario=circle, controller=aflnn, profile=paper, seed=7]')
    counts = published_counts(
        procs.publisher('--mode', 'run', '--rate', '200', '--duration', '3', '--delta', '0.002', '--radius', '0.06')
    )
    code, err = stop(rec, signal.SIGINT)
    assert code == 0, err
    run = load_run(bag)
    assert len(run.get('ball/state')) == counts['ball/state'] == 600
    assert len(run.get('controller/y/internals')) == 600
    result, _ = analyze.analyse(run, radius_m=0.06)
    # the ball runs on radius R + delta whatever the timing: rms radial error = delta exactly
    assert result['rms_radial_m'] == pytest.approx(0.002, abs=1e-9)
    assert result['mean_radial_error_m'] == pytest.approx(0.002, abs=1e-9)
    assert (result['scenario'], result['controller'], result['profile'], result['seed']) == (
        'circle',
        'aflnn',
        'paper',
        '7',
    )
    assert not result['diverged'] and not run.truncated


def test_start_gate_holds_the_gate_topic_until_every_writer_is_matched(procs, tmp_path):
    # recorder a: odometry only once both other topics have their writer matched;
    # recorder b: waits for a topic nobody publishes, so its gate opens on the timeout
    a = procs.recorder(
        tmp_path / 'a.mcap',
        'start_gate.topic:=count/odometry',
        'start_gate.after:=[count/joint_states,count/best_effort]',
    )
    b = procs._start(
        [
            sys.executable,
            '-m',
            'ballplate_record.recorder_node',
            '--ros-args',
            '-r',
            '__node:=recorder_b',
            '-p',
            f'output:={tmp_path / "b.mcap"}',
            '-p',
            'start_gate.topic:=/count/odometry',
            '-p',
            'start_gate.after:=[/gate/absent]',
            '-p',
            'start_gate.timeout_s:=1.5',
        ]
    )
    counts = published_counts(
        procs.publisher('--mode', 'count', '--rate', '500', '--duration', '1', '--linger', '1', '--subscribers', '2')
    )
    assert counts == {topic: 500 for topic in COUNT_TOPICS}
    logs = {}
    for name, proc in (('a', a), ('b', b)):
        code, err = stop(proc, signal.SIGTERM)
        assert code == 0, err
        logs[name] = err
        recorded = Counter(c.topic for c, _ in read_records(tmp_path / f'{name}.mcap')[1])
        assert recorded == {'/' + t: 500 for t in COUNT_TOPICS}, name
    log_a = logs['a']
    assert 'start gate open' in log_a and 'without' not in log_a
    assert log_a.index('start gate open') > max(
        log_a.index('recording /count/joint_states'), log_a.index('recording /count/best_effort')
    )
    assert log_a.index('start gate open') < log_a.index('recording /count/odometry')
    log_b = logs['b']
    opened = log_b[log_b.index('start gate open after') :].split()[4]
    assert float(opened) >= 1.5 and 'without: /gate/absent (0 of 0 writers matched)' in log_b
    assert log_b.index('start gate open') < log_b.index('recording /count/odometry')


# a JointState publisher named by argv[1] on /late with argv[2] reliability, for argv[3] seconds
LATE_PUBLISHER = """
import signal, sys, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
name, reliability, count = sys.argv[1], sys.argv[2], int(sys.argv[3])
stop = []
signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
node = rclpy.create_node('late_' + name)
pub = node.create_publisher(JointState, '/late', QoSProfile(depth=100, reliability=ReliabilityPolicy[reliability]))
deadline = time.monotonic() + 60
while pub.get_subscription_count() < 1:      # a reader whose QoS matches ours: the recorder's
    if time.monotonic() > deadline:
        sys.exit('no matching reader after 60 s')
    time.sleep(0.01)
print('matched', flush=True)
sent = 0
while not stop and (count == 0 or sent < count):      # count 0: until SIGTERM
    msg = JointState(name=[name])
    msg.header.stamp = node.get_clock().now().to_msg()
    pub.publish(msg)
    sent += 1
    time.sleep(0.01)
time.sleep(0.5)                              # let the last best-effort samples arrive
node.destroy_node()
rclpy.try_shutdown()
"""


def test_a_later_publisher_with_weaker_qos_is_recorded_too(procs, tmp_path):
    # the recorder re-reads the publishers' QoS only when their number changes: a best-effort
    # publisher joining a reliable one must still make it resubscribe best effort. Each publisher
    # counts its messages from the moment a reader matches it (B: only once the recorder has
    # resubscribed best effort, its reliable reader does not match B), not from its start, so a
    # loaded machine's slow discovery cannot leave B's window empty.
    bag = tmp_path / 'late.mcap'
    rec = procs.recorder(bag, 'topics:=[/late]')
    first = procs._start([sys.executable, '-c', LATE_PUBLISHER, 'A', 'RELIABLE', '0'])
    assert first.stdout.readline().strip() == 'matched', first.communicate(timeout=30)
    second = procs._start([sys.executable, '-c', LATE_PUBLISHER, 'B', 'BEST_EFFORT', '200'])
    assert second.wait(timeout=120) == 0, second.communicate()[1]
    first.send_signal(signal.SIGTERM)
    assert first.wait(timeout=30) == 0, first.communicate()[1]
    code, err = stop(rec, signal.SIGTERM)
    assert code == 0, err
    assert 'weaker QoS; resubscribing' in err
    names = Counter()
    factory = DecoderFactory()
    for schema, channel, message in make_reader(open(bag, 'rb')).iter_messages():
        names[factory.decoder_for(channel.message_encoding, schema)(message.data).name[0]] += 1
    assert names['A'] > 100 and names['B'] > 100, names  # B sent 200
