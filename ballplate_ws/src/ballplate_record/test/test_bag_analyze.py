"""bag.load_run and the analysis CLI on bags written here with known content (no ROS graph)."""

import json
import math

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from ballplate_record import analyze
from ballplate_record.bag import INTERNALS_NAMES, BagError, load_run
from ballplate_record.mcap_rosbag import BagWriter, full_message_definition
from ballplate_record.synthetic import circle_derivatives, reference_msg

R, DELTA, OMEGA, RATE = 0.06, 0.0025, 6.0, 100.0
T0_NS = 1_700_000_000 * 10**9


def stamp(msg, ns):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 10**9)
    return msg


def write_run(
    path,
    n,
    *,
    ball=lambda t: ((R + DELTA) * math.cos(OMEGA * t), (R + DELTA) * math.sin(OMEGA * t)),
    reference=True,
    internals=True,
    metadata=None,
    finish=True,
):
    bag = BagWriter(path)
    if metadata:
        bag.add_metadata('ballplate', metadata)
    types = {
        '/ball/state': 'nav_msgs/msg/Odometry',
        '/plate/joint_states': 'sensor_msgs/msg/JointState',
        '/reference/x': 'sensor_msgs/msg/JointState',
        '/reference/y': 'sensor_msgs/msg/JointState',
        '/controller/x/internals': 'sensor_msgs/msg/JointState',
    }
    ch = {topic: bag.add_topic(topic, ty, full_message_definition(ty)) for topic, ty in types.items()}
    for k in range(n):
        t = k / RATE
        ns = T0_NS + round(t * 1e9)
        odom = stamp(Odometry(), ns)
        odom.pose.pose.position.x, odom.pose.pose.position.y = ball(t)
        bag.write(ch['/ball/state'], serialize_message(odom), ns, ns)
        js = stamp(JointState(), ns)
        js.name, js.position = ['plate_y', 'plate_x'], [0.02, -0.01]  # order by name, not index
        bag.write(ch['/plate/joint_states'], serialize_message(js), ns, ns)
        if reference:
            xs, ys = circle_derivatives(R, OMEGA, t)
            bag.write(ch['/reference/x'], serialize_message(stamp(reference_msg(xs), ns)), ns, ns)
            bag.write(ch['/reference/y'], serialize_message(stamp(reference_msg(ys), ns)), ns, ns)
        if internals:
            msg = stamp(JointState(), ns)
            msg.name = list(INTERNALS_NAMES)
            msg.position = [0.3, 0.2, 0.1, 1.0, 1.0, 0.1, float(t >= 1.0)]
            bag.write(ch['/controller/x/internals'], serialize_message(msg), ns, ns)
    if finish:
        bag.finish()
    return bag


def test_load_run_arrays(tmp_path):
    path = tmp_path / 'run.mcap'
    write_run(path, 50)
    run = load_run(path)
    ball = run.get('ball/state')
    assert len(ball) == 50 and not run.truncated
    assert ball.t[1] - ball.t[0] == pytest.approx(0.01, abs=1e-6)
    assert ball['p'][0] == pytest.approx([R + DELTA, 0.0])
    joints = run.get('plate/joint_states')
    assert joints['theta'][0] == pytest.approx([-0.01, 0.02])  # [plate_x, plate_y]
    ref = run.get('reference/y')
    assert ref['derivatives'][0] == pytest.approx([0.0, R * OMEGA, 0.0, -R * OMEGA**3, 0.0])
    internals = run.get('controller/x/internals')
    assert internals['tau_afl'][0] == 0.2 and internals['nn_active'][-1] == 0.0
    assert set(run.missing) == {'ground_truth/ball/state', 'plate/effort_command', 'controller/y/internals'}
    assert 'controller/y/internals' in run.describe_missing()


def test_circle_metrics_match_hand_computation(tmp_path):
    path = tmp_path / 'circle.mcap'
    write_run(path, 800, metadata={'scenario': 'circle', 'controller': 'afl', 'seed': '4'})
    result, _ = analyze.analyse(load_run(path))
    # same phase, radius R + delta: radial and tracking error are both delta
    assert result['rms_radial_m'] == pytest.approx(DELTA, abs=1e-12)
    assert result['rms_tracking_m'] == pytest.approx(DELTA, abs=1e-9)
    assert result['radius_m'] == pytest.approx(R, rel=1e-9)
    assert result['steady_state_from_s'] == pytest.approx(3.995)  # half of the 7.99 s run
    assert (result['scenario'], result['controller'], result['seed']) == ('circle', 'afl', '4')


def test_stabilize_cli_json_and_figures(tmp_path, capsys):
    path = tmp_path / 'stab.mcap'
    target = np.array([0.1, -0.1])

    def ball(t):  # exponential approach to target + (1 mm, 0), time constant 0.4 s
        return tuple(target + [0.001, 0.0] - (target + [0.001, 0.0]) * math.exp(-t / 0.4))

    write_run(path, 600, ball=ball, reference=False)
    out = tmp_path / 'out'
    code = analyze.main(
        [
            str(path),
            '--scenario',
            'stabilize',
            '--target',
            '0.1',
            '-0.1',
            '--out',
            str(out),
            '--json',
            '--steady-from',
            '4',
        ]
    )
    assert code == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    tail = np.mean(np.exp(-np.arange(400, 600) / RATE / 0.4))
    expected = np.linalg.norm([0.001, 0.0] - (target + [0.001, 0.0]) * tail)
    assert result['steady_state_error_m'] == pytest.approx(expected, rel=1e-6)
    assert result['final_position_m'] == pytest.approx([0.101, -0.1], abs=1e-6)
    assert result['steady_state_from_s'] == 4.0
    assert {p.rsplit('/', 1)[-1] for p in result['figures']} == {
        'position.png',
        'plate_angles.png',
        'torques.png',
        'gains.png',
    }
    assert all((out / name).stat().st_size > 10_000 for name in ('position.png', 'gains.png'))
    assert json.loads((out / 'metrics.json').read_text()) == result


def test_stabilize_without_reference_or_target_is_a_clear_error(tmp_path):
    path = tmp_path / 'noref.mcap'
    write_run(path, 20, reference=False)
    with pytest.raises(BagError, match='--target'):
        analyze.analyse(load_run(path), 'stabilize')


def test_truncated_bag_is_analysed_without_modifying_it(tmp_path, capsys):
    path = tmp_path / 'killed.mcap'
    bag = write_run(path, 400, finish=False)  # never finished: chunks flushed by age only
    bag.flush()  # as if 0.5 s had passed before the kill
    data = path.read_bytes()
    path.write_bytes(data[:-5])  # and the kill came mid-write
    before = path.read_bytes()
    run = load_run(path)
    assert run.truncated and 0 < len(run.get('ball/state')) <= 400
    assert path.read_bytes() == before
    assert analyze.main([str(path), '--json', '--no-figures']) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result['truncated'] is True and result['scenario'] == 'circle'


def test_missing_ball_state_names_the_topic(tmp_path):
    path = tmp_path / 'empty.mcap'
    BagWriter(path).finish()
    with pytest.raises(BagError, match='ball/state'):
        analyze.analyse(load_run(path), 'circle')
