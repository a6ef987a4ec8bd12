"""Replay of recorded runs: the lockstep plan (pure), and open-loop replay into real controllers.

The integration tests record a short lockstep run with scripts/sim.sh, replay its sensor stream
(/clock, ball/state, plate/joint_states, reference/x|y) in lockstep into a fresh pair of
controller processes whose commands a recorder writes to a second bag, and compare: the
controllers are deterministic functions of their inputs, so with the recorded parameters the
commands must be bit-for-bit the recorded ones (AFL, and AFLNN with the same seed); with another
mode they must differ.
"""

from __future__ import annotations

import hashlib
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ballplate_common.cdr import encode_clock, leading_time_ns
from ballplate_common.testing import graph_env
from ballplate_record.bag import BagError
from ballplate_record.mcap_rosbag import BagWriter
from ballplate_record.replay_plan import (
    Batch,
    LockstepSchedule,
    StartGate,
    TimedSchedule,
    lockstep_plan,
    published_topics,
    timed_order,
)
from ballplate_record.replay_source import CLOCK_TOPIC, ReplayMessage, absolute, load_source, parse_remaps, replay_qos

REPO = Path(__file__).resolve().parents[1]
SIM_SH = REPO / 'scripts' / 'sim.sh'
SENSOR_TOPICS = ['/clock', 'ball/state', 'plate/joint_states', 'reference/x', 'reference/y']
QOS_RELIABLE = (
    '- history: unknown\n  depth: 0\n  reliability: reliable\n  durability: volatile\n'
    '  deadline:\n    sec: 9223372036\n    nsec: 854775807\n'
)


# ----------------------------------------------------------------------------- pure
def header_cdr(stamp_ns: int, frame: str = 'plate', tail: bytes = b'') -> bytes:
    frame_b = frame.encode() + b'\0'
    body = struct.pack('<iII', stamp_ns // 10**9, stamp_ns % 10**9, len(frame_b)) + frame_b
    body += b'\0' * (-len(body) % 4)
    return b'\x00\x01\x00\x00' + body + tail


def joint_state_cdr(stamp_ns: int, names: list[str]) -> bytes:
    tail = struct.pack('<I', len(names))
    for n in names:
        nb = n.encode() + b'\0'
        tail += struct.pack('<I', len(nb)) + nb + b'\0' * (-len(nb) % 4)
    return header_cdr(stamp_ns, tail=tail + struct.pack('<III', 0, 0, 0))


def write_bag(path: Path, messages, qos: str = QOS_RELIABLE) -> None:
    """messages: (topic, type, data, log_ns); schemas are one-line stand-ins starting with a
    Header (the replay reads only the first field of a definition)."""
    bag = BagWriter(path)
    channels = {}
    for topic, type_name, data, log_ns in messages:
        if topic not in channels:
            definition = (
                'builtin_interfaces/Time clock\n' if type_name.endswith('Clock') else 'std_msgs/Header header\n'
            )
            channels[topic] = bag.add_topic(topic, type_name, definition, offered_qos_profiles=qos)
        bag.write(channels[topic], data, log_ns)
    bag.finish()


MS = 1_000_000


def test_qos_takes_the_strongest_offer_and_recorded_depth():
    two = QOS_RELIABLE + QOS_RELIABLE.replace('reliable', 'best_effort').replace('volatile', 'transient_local').replace(
        'depth: 0', 'depth: 7'
    )
    q = replay_qos(two, default_depth=55)
    assert (q.reliability, q.durability, q.depth) == ('reliable', 'transient_local', 7)
    assert q.deadline_ns is None  # infinite = rmw default
    q = replay_qos(QOS_RELIABLE.replace('reliable', 'best_effort'), default_depth=55)
    assert (q.reliability, q.durability, q.depth, q.recorded) == ('best_effort', 'volatile', 55, True)
    assert replay_qos('').recorded is False
    with pytest.raises(BagError):
        replay_qos('- [not, a, profile]')


def test_remaps_and_names():
    assert parse_remaps(['plate/effort_command:=recorded/cmd']) == {'/plate/effort_command': '/recorded/cmd'}
    assert absolute('ball/state') == absolute('/ball/state') == '/ball/state'
    with pytest.raises(ValueError):
        parse_remaps(['plate/effort_command'])


def synthetic_run(tmp_path: Path) -> Path:
    """Three lockstep steps as a recorder sees them: receive order scrambled across topics, a
    reference one period ahead with one tick missing (stamp 20 ms), a re-sent step."""
    js, odo, cl = 'sensor_msgs/msg/JointState', 'nav_msgs/msg/Odometry', 'rosgraph_msgs/msg/Clock'
    ref = lambda t: joint_state_cdr(t, ['d0', 'd1', 'd2', 'd3', 'd4'])  # noqa: E731
    msgs = [
        ('/reference/x', js, ref(0), 0),
        ('/reference/x', js, ref(10 * MS), 0),
        ('/plate/joint_states', js, joint_state_cdr(0, ['plate_x', 'plate_y']), 0),
        ('/clock', cl, encode_clock(0), 0),
        ('/ball/state', odo, header_cdr(0), 0),
        ('/plate/effort_command', js, joint_state_cdr(0, ['plate_y']), 0),
        ('/plate/effort_command', js, joint_state_cdr(0, ['plate_x']), 0),
        ('/clock', cl, encode_clock(10 * MS), 10 * MS),
        ('/ball/state', odo, header_cdr(10 * MS), 10 * MS),
        ('/plate/joint_states', js, joint_state_cdr(10 * MS, ['plate_x', 'plate_y']), 10 * MS),
        ('/plate/joint_states', js, joint_state_cdr(10 * MS, ['plate_x', 'plate_y']), 10 * MS),
        ('/reference/x', js, ref(30 * MS), 20 * MS),  # the 20 ms tick was skipped
        ('/clock', cl, encode_clock(20 * MS), 20 * MS),
        ('/ball/state', odo, header_cdr(20 * MS), 20 * MS),
        ('/plate/joint_states', js, joint_state_cdr(20 * MS, ['plate_x', 'plate_y']), 20 * MS),
    ]
    path = tmp_path / 'synthetic.mcap'
    write_bag(path, msgs)
    return path


def test_lockstep_plan_orders_by_sample_time_and_releases_what_a_step_waits_for(tmp_path):
    source = load_source(synthetic_run(tmp_path), SENSOR_TOPICS[:-1])
    assert source.answers_per_stamp == {'/plate/effort_command': 2}  # both joints answer a step
    batches = lockstep_plan(source)
    plan = [[(m.topic, m.time_ns // MS) for m in b.messages] for b in batches]
    assert [b.step_ns for b in batches] == [0, 10 * MS, 20 * MS]
    # clock first, the step last; the reference stamped >= the step is out before the step
    assert plan[0] == [('/clock', 0), ('/reference/x', 0), ('/ball/state', 0), ('/plate/joint_states', 0)]
    assert plan[1] == [
        ('/clock', 10),
        ('/reference/x', 10),
        ('/ball/state', 10),
        ('/plate/joint_states', 10),
    ]  # the re-sent step is dropped
    assert plan[2] == [('/clock', 20), ('/ball/state', 20), ('/reference/x', 30), ('/plate/joint_states', 20)]


def test_lockstep_plan_synthesises_the_clock_of_a_hardware_bag(tmp_path):
    source = load_source(synthetic_run(tmp_path), ['ball/state', 'plate/joint_states'])
    batches = lockstep_plan(source)
    clocks = [leading_time_ns(m.data) for b in batches for m in b.messages if m.topic == CLOCK_TOPIC]
    assert clocks == [0, 10 * MS, 20 * MS]


def test_a_zero_stamp_is_t0_on_sim_time_and_unset_on_wall_clock(tmp_path):
    # Seen in CI: the recorder received the t = 0 step only after /clock said 10 ms. The step is
    # still the sample at t = 0 (taken as its receive time, the replay had published a stamp-0 step
    # and waited for answers stamped 10 ms).
    js, cl = 'sensor_msgs/msg/JointState', 'rosgraph_msgs/msg/Clock'
    step = lambda t: joint_state_cdr(t, ['plate_x', 'plate_y'])  # noqa: E731
    late = tmp_path / 'late.mcap'
    write_bag(
        late,
        [
            ('/clock', cl, encode_clock(0), 0),
            ('/clock', cl, encode_clock(10 * MS), 10 * MS),
            ('/plate/joint_states', js, step(0), 10 * MS),
            ('/plate/joint_states', js, step(10 * MS), 10 * MS),
        ],
    )
    batches = lockstep_plan(load_source(late))
    assert [(b.step_ns, leading_time_ns(b.step.data)) for b in batches] == [(0, 0), (10 * MS, 10 * MS)]
    wall = tmp_path / 'wall.mcap'
    t0 = 1_800_000_000 * 10**9
    write_bag(
        wall,
        [
            ('/plate/joint_states', js, step(0), t0 + 5 * MS),
            ('/plate/joint_states', js, step(t0 + 10 * MS), t0 + 10 * MS),
        ],
    )
    assert [b.step_ns for b in lockstep_plan(load_source(wall))] == [t0 + 5 * MS, t0 + 10 * MS]


def test_timed_order_is_the_recorded_receive_order(tmp_path):
    source = load_source(synthetic_run(tmp_path))
    order = timed_order(source)
    assert [m.log_ns for m in order] == sorted(m.log_ns for m in order)
    assert len(order) == 15  # everything, repeats included


def message(topic: str, log_ms: int, time_ms: int | None = None) -> ReplayMessage:
    t = log_ms if time_ms is None else time_ms
    return ReplayMessage(topic, b'', log_ms * MS, t * MS, 0)


def test_timed_schedule_releases_each_message_at_its_scaled_receive_time():
    order = [message('/a', 100), message('/b', 110), message('/a', 130)]
    timed = TimedSchedule(order, rate=2.0)  # twice as fast: 10 ms in 5 ms
    assert timed.due(0.0) == order[:1]  # the first at once
    assert timed.due(0.004) == []  # 8 ms of recorded time
    assert timed.due(0.006) == order[1:2]  # 12 ms >= 10 ms
    assert timed.due(0.014) == [] and not timed.done  # 28 ms < 30 ms
    assert timed.due(0.016) == order[2:] and timed.done
    assert timed.due(1.0) == []
    with pytest.raises(ValueError):
        TimedSchedule(order, rate=0.0)


def test_start_gate_settles_and_times_out():
    gate = StartGate(settle_s=0.2, timeout_s=60.0, t0=100.0)
    assert gate.update(100.0, ready=False) == StartGate.WAIT
    assert gate.update(100.1, ready=True) == StartGate.WAIT
    assert gate.update(100.2, ready=False) == StartGate.WAIT  # a reader went away: settle again
    assert gate.update(100.3, ready=True) == StartGate.WAIT
    assert gate.update(100.45, ready=True) == StartGate.WAIT  # 0.15 s of 0.2
    assert not gate.started
    assert gate.update(100.6, ready=True) == StartGate.START
    assert gate.started_at == 100.6
    assert gate.update(500.0, ready=False) == StartGate.START  # once started, started
    late = StartGate(settle_s=0.2, timeout_s=60.0, t0=0.0)
    assert late.update(60.0, ready=False) == StartGate.WAIT
    assert late.update(60.5, ready=False) == StartGate.TIMEOUT


def lockstep_batches() -> list[Batch]:
    step0, step10 = message('/plate/joint_states', 0), message('/plate/joint_states', 10)
    return [
        Batch([message('/clock', 0), step0], 0, step0),
        Batch([message('/clock', 10), step10], 10 * MS, step10),
        Batch([message('/reference/x', 30)]),
    ]  # what no step waited for


def test_lockstep_schedule_waits_for_every_joint_resends_and_times_out():
    batches = lockstep_batches()
    plan = LockstepSchedule(batches, answers=2, answer_timeout_s=10.0, resend_period_s=0.2)
    assert plan.release(0.0) is batches[0]
    assert plan.release(0.01) is None  # step 0 awaits its answers
    assert not plan.answer(10 * MS, ['plate_x'])  # another step's stamp: ignored
    assert not plan.answer(0, ['plate_x'])
    assert not plan.answer(0, ['plate_x'])  # the same joint twice is one
    assert plan.resend(0.1) is None
    assert plan.resend(0.3) is batches[0].step  # 0.3 s > 0.2 s since sent
    assert plan.resend(0.4) is None  # 0.1 s since the re-send
    assert plan.resend(0.55) is batches[0].step
    assert not plan.timed_out(10.0)  # 10 s since first sent: not over
    assert plan.timed_out(10.01)
    assert plan.answer(0, ['plate_y']) and plan.waiting is None
    assert plan.release(11.0) is batches[1]
    assert plan.answer(10 * MS, ['plate_x', 'plate_y'])  # one message may answer both
    assert plan.release(11.1) is batches[2] and plan.waiting is None  # no step: no wait
    assert plan.release(11.2) is None and plan.done


def test_lockstep_schedule_without_answers_releases_every_batch():
    batches = lockstep_batches()
    plan = LockstepSchedule(batches, answers=0, answer_timeout_s=10.0, resend_period_s=0.2)
    assert [plan.release(0.0) for _ in range(4)] == batches + [None]
    assert plan.done and not plan.timed_out(100.0) and plan.resend(100.0) is None


def test_lockstep_publishes_a_synthesised_clock_only_where_the_bag_has_none(tmp_path):
    hardware = load_source(synthetic_run(tmp_path), ['ball/state', 'plate/joint_states'])
    assert set(published_topics(hardware, lockstep=True)) == {CLOCK_TOPIC, '/ball/state', '/plate/joint_states'}
    assert CLOCK_TOPIC not in published_topics(hardware, lockstep=False)
    sim = load_source(synthetic_run(tmp_path), SENSOR_TOPICS[:-1])
    assert published_topics(sim, lockstep=True) == sim.topics


def test_bad_bags_get_clear_errors(tmp_path):
    path = synthetic_run(tmp_path)
    with pytest.raises(BagError, match='no topic /nope'):
        load_source(path, ['nope'])
    not_mcap = tmp_path / 'x.mcap'
    not_mcap.write_bytes(b'hello world, not a bag')
    with pytest.raises(BagError, match='not an MCAP'):
        load_source(not_mcap)
    with pytest.raises(BagError, match='no such file'):
        load_source(tmp_path / 'missing.mcap')
    cut = tmp_path / 'cut.mcap'
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    source = load_source(cut)
    assert source.truncated


def test_replay_cli_lists_and_never_modifies_the_bag(tmp_path):
    path = synthetic_run(tmp_path)
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    proc = subprocess.run(
        [
            sys.executable,
            '-m',
            'ballplate_record.replay',
            str(path),
            '--list',
            '--remap',
            'plate/effort_command:=recorded/cmd',
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert '-> /recorded/cmd' in proc.stdout and 'reliable/volatile' in proc.stdout
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before
    proc = subprocess.run(
        [sys.executable, '-m', 'ballplate_record.replay', str(path), '--lockstep', '--topics', 'ball/state'],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 1 and 'step topic /plate/joint_states' in proc.stderr


# ----------------------------------------------------------------------------- integration
def missing_samples(bag: Path, steps: int) -> dict:
    """What a bag of a `steps`-period lockstep run lacks: sample stamps of the sensor topics
    and (joint, stamp) answers on plate/effort_command."""
    stamps = {k * 10 * MS for k in range(steps + 1)}
    source = load_source(bag, SENSOR_TOPICS)
    missing = {}
    for topic in ('/clock', '/ball/state', '/plate/joint_states'):
        lacking = stamps - {m.time_ns for m in source.messages if m.topic == topic}
        if lacking:
            missing[topic] = sorted(lacking)[:5]
    answered = set(commands(bag))
    lacking = {(j, t) for j in ('plate_x', 'plate_y') for t in stamps} - answered
    if lacking:
        missing['/plate/effort_command'] = sorted(lacking)[:5]
    return missing


def record(tmp_path_factory, controller: str, seed: int) -> Path:
    """A 3 s lockstep run whose bag holds every step's inputs and both controllers' answers.

    The replay can only reproduce what was recorded. sim.sh holds the start until the recorder
    hears every writer (its start gate); a bag that still lacks samples is recorded again, at most
    three times, and the test fails naming what was missing.
    """
    missing = {}
    for _attempt in range(3):
        out = tmp_path_factory.mktemp(f'recorded_{controller}')
        proc = subprocess.run(
            [
                str(SIM_SH),
                '--scenario',
                'stabilize',
                '--controller',
                controller,
                '--duration',
                '3',
                '--seed',
                str(seed),
                '--out',
                str(out),
            ],
            env=graph_env(),
            capture_output=True,
            text=True,
            timeout=180,
        )
        assert proc.returncode == 0, proc.stdout + proc.stderr
        bag = out / 'run.mcap'
        missing = missing_samples(bag, 300)
        if not missing:
            return bag
    raise AssertionError(f'three recordings missed samples of the run: {missing}')


@pytest.fixture(scope='module')
def afl_bag(tmp_path_factory):
    return record(tmp_path_factory, 'afl', 0)


@pytest.fixture(scope='module')
def aflnn_bag(tmp_path_factory):
    return record(tmp_path_factory, 'aflnn', 5)


def replay_into_controllers(bag: Path, out: Path, mode: str, seed: int) -> Path:
    """Lockstep replay of bag's sensor stream into two fresh controllers; their commands are
    recorded to out/replayed.mcap."""
    out.mkdir(parents=True, exist_ok=True)
    env = graph_env()
    py = sys.executable
    output = out / 'replayed.mcap'
    logs = {name: open(out / f'{name}.log', 'w') for name in ('recorder', 'cx', 'cy', 'replay')}
    procs = []

    def start(name, cmd):
        procs.append(
            subprocess.Popen(cmd, env=env, stdout=logs[name], stderr=subprocess.STDOUT, start_new_session=True)
        )

    try:
        start(
            'recorder',
            [
                py,
                '-m',
                'ballplate_record.recorder_node',
                '--ros-args',
                '-p',
                'use_sim_time:=true',
                '-p',
                f'output:={output}',
                '-p',
                'topics:=[plate/effort_command,controller/x/internals,controller/y/internals]',
                '-p',
                'start_gate.after:=[plate/effort_command,controller/x/internals,controller/y/internals]',
            ],
        )
        for axis, name in (('x', 'cx'), ('y', 'cy')):
            start(
                name,
                [
                    py,
                    '-m',
                    'ballplate_control.controller_node',
                    '--ros-args',
                    '-r',
                    f'__node:=controller_{axis}',
                    '-p',
                    'use_sim_time:=true',
                    '-p',
                    f"axis:='{axis}'",
                    '-p',
                    f'mode:={mode}',
                    '-p',
                    f'seed:={seed}',
                ],
            )
        # the recorder hears both controllers (discovery is pairwise: the replay seeing them is
        # not the recorder seeing them)
        deadline = time.monotonic() + 60
        while 'start gate open' not in (out / 'recorder.log').read_text():
            assert time.monotonic() < deadline, (out / 'recorder.log').read_text()
            assert all(p.poll() is None for p in procs), 'a process died at start'
            time.sleep(0.1)
        start(
            'replay',
            [
                py,
                '-m',
                'ballplate_record.replay',
                str(bag),
                '--lockstep',
                '--topics',
                *SENSOR_TOPICS,
                '--wait-subscribers',
                '2',
                '--startup-timeout',
                '30',
            ],
        )
        replay = procs[-1]
        deadline = time.monotonic() + 120
        while replay.poll() is None:
            dead = [p for p in procs[:-1] if p.poll() is not None]
            assert not dead and time.monotonic() < deadline, '\n'.join(
                (out / f'{n}.log').read_text()[-2000:] for n in logs
            )
            time.sleep(0.1)
        assert replay.returncode == 0, (out / 'replay.log').read_text()
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        for f in logs.values():
            f.close()
    return output


def commands(path: Path) -> dict:
    """(joint, stamp ns) -> effort, of every command in a bag (a repeat must agree)."""
    from mcap_ros2.decoder import DecoderFactory

    from ballplate_record.bag import read_records

    raw, records = read_records(path, topics=['/plate/effort_command'])
    out = {}
    decoder = None
    for channel, message in records:
        decoder = decoder or DecoderFactory().decoder_for(channel.message_encoding, raw.schemas[channel.schema_id])
        msg = decoder(message.data)
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        for joint, effort in zip(msg.name, msg.effort, strict=True):
            out.setdefault((joint, stamp), []).append(effort)
    # the last message of each controller is the zero it leaves behind on exit
    return {k: v[0] for k, v in out.items()}


def compare(recorded: dict, replayed: dict) -> tuple[int, int]:
    # The final sample of a run is answered after the simulator stopped, and the zero a controller
    # leaves behind on exit carries that same stamp: which of the two a bag holds first is a race,
    # so the last stamp of each joint is not compared.
    last = {}
    for joint, stamp in set(recorded) | set(replayed):
        last[joint] = max(last.get(joint, stamp), stamp)
    common = sorted(k for k in set(recorded) & set(replayed) if k[1] != last[k[0]])
    equal = sum(recorded[k] == replayed[k] for k in common)
    return len(common), equal


@pytest.mark.integration
def test_lockstep_replay_reproduces_the_recorded_afl_commands(afl_bag, tmp_path):
    before = hashlib.sha256(afl_bag.read_bytes()).hexdigest()
    replayed = commands(replay_into_controllers(afl_bag, tmp_path, 'afl', 0))
    recorded = commands(afl_bag)
    common, equal = compare(recorded, replayed)
    assert common >= 2 * 299, (common, len(recorded), len(replayed))
    assert equal == common
    assert any(abs(v) > 1e-3 for v in recorded.values())  # a run that did something
    assert hashlib.sha256(afl_bag.read_bytes()).hexdigest() == before


@pytest.mark.integration
def test_lockstep_replay_reproduces_aflnn_with_the_same_seed(aflnn_bag, tmp_path):
    replayed = commands(replay_into_controllers(aflnn_bag, tmp_path, 'aflnn', 5))
    common, equal = compare(commands(aflnn_bag), replayed)
    assert common >= 2 * 299
    assert equal == common


@pytest.mark.integration
def test_a_different_controller_gives_different_commands(afl_bag, tmp_path):
    recorded = commands(afl_bag)
    replayed = commands(replay_into_controllers(afl_bag, tmp_path, 'aflnn', 0))
    common, equal = compare(recorded, replayed)
    assert common >= 2 * 299
    # the NN compensator is off for its first second (activation_delay), on after it
    late = [k for k in set(recorded) & set(replayed) if k[1] > 1.5e9]
    assert late and sum(recorded[k] != replayed[k] for k in late) > 0.9 * len(late)
