"""The viewer (sim.sh --view, issue 16) as Foxglove sees it: a WebSocket client speaking the
Foxglove protocol to a real-time run, the messages decoded with the schemas the server advertised.

The client (package ``websockets``): subprotocol ``foxglove.sdk.v1`` (the one foxglove-sdk 0.30
accepts; the messages are those of the ``foxglove.websocket.v1`` spec), JSON ``serverInfo`` and
``advertise`` from the server, ``subscribe`` from the client, binary message data (opcode 0x01,
subscription id u32 LE, log time u64 LE, payload). ROS channels are decoded as CDR with their ros2msg
schema (mcap_ros2), the scene's channels as protobuf with the FileDescriptorSet they carry (the
small wire reader below: no protobuf package is needed).
"""

from __future__ import annotations

import asyncio
import base64
import json
import math
import os
import re
import signal
import struct
import subprocess
import time
from pathlib import Path

import pytest

from ballplate_common import cdr
from ballplate_common.testing import graph_env, stat_fields

REPO = Path(__file__).resolve().parents[1]
SIM_SH = REPO / 'scripts' / 'sim.sh'
HW_SH = REPO / 'scripts' / 'hw.sh'
SUBPROTOCOL = 'foxglove.sdk.v1'
RATE_HZ = 100.0
SCENE_HZ = 30.0
pytestmark = pytest.mark.integration


# ----------------------------------------------------------------------------- protobuf, by hand
def _varint(data: bytes, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, pos
        shift += 7


def wire_fields(data: bytes):
    """(field number, wire type, value) of a protobuf message: ints for varints, bytes for the
    rest (fixed64 / fixed32 as their 8 / 4 bytes)."""
    pos = 0
    while pos < len(data):
        key, pos = _varint(data, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(data, pos)
        elif wire == 1:
            value, pos = data[pos : pos + 8], pos + 8
        elif wire == 2:
            size, pos = _varint(data, pos)
            value, pos = data[pos : pos + size], pos + size
        elif wire == 5:
            value, pos = data[pos : pos + 4], pos + 4
        else:
            raise ValueError(f'wire type {wire}')
        yield number, wire, value


class Protobuf:
    """Decodes the messages of a FileDescriptorSet (a channel's protobuf schema) into dicts."""

    def __init__(self, descriptor_set: bytes):
        self.messages: dict[str, dict[int, tuple[str, int, str, bool]]] = {}
        for number, _, file in wire_fields(descriptor_set):
            if number != 1:
                continue
            package = next((v.decode() for n, _, v in wire_fields(file) if n == 2), '')
            for n, _, message in wire_fields(file):
                if n == 4:
                    self._message(package, message)

    def _message(self, scope: str, message: bytes) -> None:
        name = next(v.decode() for n, _, v in wire_fields(message) if n == 1)
        full = f'{scope}.{name}' if scope else name
        fields = {}
        for n, _, value in wire_fields(message):
            if n == 2:  # FieldDescriptorProto: name 1, number 3, label 4, type 5, type_name 6
                f = {k: v for k, _, v in wire_fields(value)}
                fields[f[3]] = (f[1].decode(), f[5], f.get(6, b'').decode().lstrip('.'), f.get(4) == 3)
            elif n == 3:
                self._message(full, value)
        self.messages[full] = fields

    def decode(self, name: str, data: bytes) -> dict:
        out: dict = {}
        fields = self.messages[name]
        for number, _wire, value in wire_fields(data):
            if number not in fields:
                continue
            fname, ftype, tname, repeated = fields[number]
            if ftype == 11:  # a message
                item = self.decode(tname, value)
            elif ftype == 9:
                item = value.decode()
            elif ftype == 1:  # double (packed repeated doubles too)
                items = struct.unpack(f'<{len(value) // 8}d', value)
                if repeated:
                    out.setdefault(fname, []).extend(items)
                    continue
                item = items[0]
            elif ftype == 8:
                item = bool(value)
            else:
                item = value
            if repeated:
                out.setdefault(fname, []).append(item)
            else:
                out[fname] = item
        return out


# ----------------------------------------------------------------------------- the client
class Client:
    """One connection: the channels the server advertised, subscriptions, decoded messages."""

    def __init__(self, ws):
        self.ws = ws
        self.info: dict = {}
        self.channels: dict[str, dict] = {}  #: topic -> the advertised channel
        self.statuses: list[dict] = []
        self.parameter_values: dict[str, list[dict]] = {}  #: request id -> parameters
        self._subs: dict[int, str] = {}
        self._decoders: dict[str, object] = {}

    async def hello(self, want: set[str], timeout: float = 20.0) -> None:
        """serverInfo, then advertisements until every topic in `want` is there."""
        deadline = time.monotonic() + timeout
        while not (self.info and want <= set(self.channels)):
            left = deadline - time.monotonic()
            assert left > 0, f'advertised {sorted(self.channels)}, wanted {sorted(want)}'
            await self.recv(left)

    async def recv(self, timeout: float):
        """The next message: JSON ops are kept (serverInfo, advertise, status); returns
        (topic, log time ns, payload) for message data, else None."""
        msg = await asyncio.wait_for(self.ws.recv(), timeout)
        if isinstance(msg, str):
            op = json.loads(msg)
            if op['op'] == 'serverInfo':
                self.info = op
            elif op['op'] == 'advertise':
                for channel in op['channels']:
                    self.channels[channel['topic']] = channel
            elif op['op'] == 'status':
                self.statuses.append(op)
            elif op['op'] == 'parameterValues':
                self.parameter_values[op.get('id', '')] = op['parameters']
            return None
        assert msg[0] == 0x01, f'binary opcode {msg[0]}'
        sub, log_time = struct.unpack_from('<IQ', msg, 1)
        return self._subs[sub], log_time, bytes(msg[13:])

    async def parameters(self, op: str, timeout: float = 10.0, **fields) -> dict:
        """getParameters / setParameters, and the server's parameterValues answer as {name: value}."""
        request = f'{op}-{len(self.parameter_values)}'
        await self.ws.send(json.dumps({'op': op, 'id': request, **fields}))
        deadline = time.monotonic() + timeout
        while request not in self.parameter_values:
            left = deadline - time.monotonic()
            assert left > 0, f'no parameterValues for {op} in {timeout} s'
            try:
                await self.recv(left)
            except TimeoutError:
                pass
        return {p['name']: p.get('value') for p in self.parameter_values[request]}

    async def subscribe(self, topics) -> None:
        subs = []
        for topic in topics:
            sub = len(self._subs) + 1
            self._subs[sub] = topic
            subs.append({'id': sub, 'channelId': self.channels[topic]['id']})
        await self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))

    def decode(self, topic: str, payload: bytes):
        channel = self.channels[topic]
        if topic not in self._decoders:
            if channel['schemaEncoding'] == 'ros2msg':
                from mcap.records import Schema
                from mcap_ros2.decoder import DecoderFactory

                schema = Schema(id=1, name=channel['schemaName'], encoding='ros2msg', data=channel['schema'].encode())
                self._decoders[topic] = DecoderFactory().decoder_for(channel['encoding'], schema)
            else:
                assert channel['schemaEncoding'] == 'protobuf' and channel['encoding'] == 'protobuf'
                proto = Protobuf(base64.b64decode(channel['schema']))
                name = channel['schemaName']
                self._decoders[topic] = lambda data: proto.decode(name, data)
        return self._decoders[topic](payload)  # type: ignore[operator]

    async def flowing(self, topics: set[str], timeout: float = 30.0) -> None:
        """Wait until a message of each topic arrived: the graph runs (sim.sh prints the URL once
        the viewer listens, which may be seconds before the simulator starts on a loaded machine)."""
        seen: set[str] = set()
        deadline = time.monotonic() + timeout
        while not topics <= seen:
            left = deadline - time.monotonic()
            assert left > 0, f'no message on {sorted(topics - seen)} in {timeout} s'
            try:
                got = await self.recv(left)
            except TimeoutError:
                continue
            if got is not None:
                seen.add(got[0])

    async def collect(self, seconds: float) -> dict[str, list[tuple[float, int, bytes]]]:
        """Every message data for `seconds`: topic -> [(receive time, log time, payload)]."""
        out: dict[str, list] = {}
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                got = await self.recv(left)
            except TimeoutError:
                break
            if got is not None:
                out.setdefault(got[0], []).append((time.monotonic(), got[1], got[2]))
        return out


async def connect(url: str, want: set[str]) -> Client:
    import websockets

    ws = await websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=10)
    assert ws.subprotocol == SUBPROTOCOL
    client = Client(ws)
    await client.hello(want)
    # A moment before subscribing: foxglove-sdk 0.30 may send a new channel's advertisement before
    # its server accepts subscriptions to it ("attempted to subscribe to unknown channel", seen
    # once in 5 runs when the channel was created while the client connected)
    await client.collect(0.5)
    return client


# ----------------------------------------------------------------------------- the run
class Run:
    def __init__(self, proc: subprocess.Popen, out: Path, url: str, header: list[str]):
        self.proc, self.out, self.url, self.header = proc, out, url, header

    def log(self, node: str) -> str:
        """A node's log; the viewer's: its lines in the log of the recorder's process, which it
        runs in (ballplate_bringup.observers)."""
        if node == 'viewer':
            text = (self.out / 'logs' / 'recorder.log').read_text(errors='replace')
            return '\n'.join(line for line in text.splitlines() if '[viewer]' in line)
        return (self.out / 'logs' / f'{node}.log').read_text(errors='replace')

    def zero_torque(self) -> list[str]:
        """The controllers' zero-torque answers, each with its reason (controller_node._answer_zero):
        what a failure of the loop under the viewer is read from."""
        lines = []
        for node in ('controller_x', 'controller_y'):
            path = self.out / 'logs' / f'{node}.log'
            if path.exists():
                lines += [line for line in path.read_text(errors='replace').splitlines() if 'zero torque at' in line]
        return lines

    def finish(self, timeout: float = 120.0) -> tuple[int, str]:
        rest, _ = self.proc.communicate(timeout=timeout)
        return self.proc.returncode, '\n'.join(self.header) + '\n' + rest


def start(out: Path, *options: str, duration: float, script: Path = SIM_SH, realtime: bool = True) -> Run:
    """sim.sh in real time (or hw.sh, `script`) with the viewer on a free port (a params file:
    port 0), until it prints the viewer's URL."""
    out.mkdir(parents=True, exist_ok=True)
    params = out / 'viewer.yaml'
    params.write_text('viewer:\n  ros__parameters:\n    port: 0\n')
    env = graph_env()
    proc = subprocess.Popen(
        [
            str(script),
            *(['--realtime'] if script == SIM_SH and realtime else []),
            '--scenario',
            'stabilize',
            '--duration',
            str(duration),
            '--params',
            str(params),
            '--out',
            str(out / 'run'),
            *options,
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    header: list[str] = []
    assert proc.stdout is not None
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        header.append(line.rstrip('\n'))
        match = re.match(r'viewer:\s+(ws://127\.0\.0\.1:\d+)\s', line)
        if match:
            return Run(proc, out / 'run', match.group(1), header)
    proc.send_signal(signal.SIGINT)
    rest, _ = proc.communicate(timeout=60)
    raise AssertionError('sim.sh printed no viewer URL:\n' + '\n'.join(header) + rest)


@pytest.fixture(scope='module')
def steer_run(tmp_path_factory):
    run = start(tmp_path_factory.mktemp('viewer_steer'), '--view-steer', duration=60.0)
    yield run
    if run.proc.poll() is None:
        run.proc.send_signal(signal.SIGINT)
        run.proc.communicate(timeout=60)


def ball_position(client: Client, payload: bytes) -> tuple[float, float]:
    msg = client.decode('/ball/state', payload)
    return msg.pose.pose.position.x, msg.pose.pose.position.y


async def settle_at(client: Client, goal, seconds: float, hold: float = 1.0) -> tuple[float, float]:
    """Wait (at most `seconds`) until the ball has stayed within 5 mm of `goal` for `hold` s;
    the last position. AssertionError if it did not."""
    end = time.monotonic() + seconds
    inside_since = None
    last = (math.nan, math.nan)
    while time.monotonic() < end:
        try:
            got = await client.recv(end - time.monotonic())
        except TimeoutError:
            break
        if got is None or got[0] != '/ball/state':
            continue
        last = ball_position(client, got[2])
        near = math.dist(last, goal) < 0.005
        now = time.monotonic()
        inside_since = (inside_since or now) if near else None
        if inside_since is not None and now - inside_since >= hold:
            return last
    raise AssertionError(f'the ball did not settle within 5 mm of {goal} in {seconds} s (last at {last})')


# ----------------------------------------------------------------------------- the tests
ROS_TOPICS = {'/ball/state', '/plate/joint_states', '/reference/x', '/reference/y', '/plate/effort_command'}
SCENE = {'/viewer/scene', '/viewer/transforms'}


SCENE_TOPICS = ('/plate/joint_states', '/ball/state', '/reference/x', '/reference/y')


def test_channels_rates_and_decoded_messages(steer_run):
    # no client yet: the viewer reads nothing (each reader costs each writer a send per sample)
    assert ']: reading ' not in steer_run.log('viewer')

    async def session():
        client = await connect(steer_run.url, ROS_TOPICS | SCENE)
        assert 'clientPublish' in client.info['capabilities']
        for topic in ROS_TOPICS:
            channel = client.channels[topic]
            assert channel['encoding'] == 'cdr' and channel['schemaEncoding'] == 'ros2msg'
            assert channel['schemaName'].count('/') == 2 and channel['schema']
        assert client.channels['/ball/state']['schemaName'] == 'nav_msgs/msg/Odometry'
        assert 'MSG: geometry_msgs/PoseWithCovariance' in client.channels['/ball/state']['schema']
        assert client.channels['/viewer/scene']['schemaName'] == 'foxglove.SceneUpdate'
        assert client.channels['/viewer/transforms']['schemaName'] == 'foxglove.FrameTransforms'
        await client.subscribe(['/ball/state', '/plate/joint_states', *sorted(SCENE)])
        await client.flowing({'/ball/state', '/plate/joint_states', *SCENE})
        await client.collect(1.0)
        window = 5.0
        got = await client.collect(window)
        # watching the scene: its four topics are read (the references only for it)
        watching = re.findall(r'\]: reading (\S+)', steer_run.log('viewer'))
        await client.ws.close()
        return client, got, window, watching

    client, got, window, watching = asyncio.run(session())
    assert sorted(watching) == sorted(SCENE_TOPICS), watching
    rates = {topic: len(got.get(topic, [])) / window for topic in ('/ball/state', '/plate/joint_states', *SCENE)}
    print('rates seen by the client, Hz:', rates)
    assert rates['/ball/state'] >= 0.9 * RATE_HZ, rates
    assert rates['/plate/joint_states'] >= 0.9 * RATE_HZ, rates
    for topic in SCENE:
        assert rates[topic] >= 0.9 * SCENE_HZ, rates
    # passed through as published: the payload is the CDR the simulator wrote, stamps 10 ms apart
    stamps = [cdr.decode_odometry(p).stamp_ns for _, _, p in got['/ball/state']]
    assert len(set(stamps)) >= 0.9 * RATE_HZ * window
    gaps = sorted(b - a for a, b in zip(stamps, stamps[1:], strict=False))
    assert gaps[len(gaps) // 2] == pytest.approx(10_000_000, abs=1_000_000)
    # forwarded in one go every forward_period (33 ms): the client wakes ~30 times a second, not per
    # sample (bursts: arrivals less than 3 ms apart), each message with its arrival at the viewer as
    # log time (10 ms apart, as the samples are, not clumped as forwarded)
    arrivals = sorted(t for topic in ('/ball/state', '/plate/joint_states') for t, _, _ in got[topic])
    bursts = 1 + sum(1 for a, b in zip(arrivals, arrivals[1:], strict=False) if b - a > 0.003)
    assert bursts / window <= 2 * SCENE_HZ, (bursts, len(arrivals))  # per sample: >= 2 * 0.9 * RATE_HZ
    log_times = [log_time for _, log_time, _ in got['/ball/state']]
    log_gaps = sorted(b - a for a, b in zip(log_times, log_times[1:], strict=False))
    assert log_gaps[len(log_gaps) // 2] == pytest.approx(10_000_000, abs=3_000_000)
    odom = client.decode('/ball/state', got['/ball/state'][-1][2])
    assert odom.header.frame_id == 'plate' and odom.child_frame_id == 'ball'
    joints = client.decode('/plate/joint_states', got['/plate/joint_states'][-1][2])
    assert list(joints.name) == ['plate_x', 'plate_y'] and len(joints.position) == 2
    # the scene: the plate, the ball where ball/state says (within a scene period of motion)
    scene = client.decode('/viewer/scene', got['/viewer/scene'][-1][2])
    entities = {e['id']: e for e in scene['entities']}
    assert {'plate', 'ball', 'trail', 'reference'} <= set(entities)
    assert all(e['frame_id'] == 'plate' and e.get('frame_locked') for e in entities.values())
    size = entities['plate']['cubes'][0]['size']
    assert (size['x'], size['y']) == pytest.approx((0.3, 0.3))
    centre = entities['ball']['spheres'][0]['pose']['position']
    assert math.dist((centre['x'], centre['y']), (odom.pose.pose.position.x, odom.pose.pose.position.y)) < 0.003
    assert centre['z'] == pytest.approx(0.013)
    assert len(entities['trail']['lines'][0]['points']) >= 100
    # the transform tree: world -> plate at the joint angles (eq. 2 as a quaternion), plate -> ball
    tf = client.decode('/viewer/transforms', got['/viewer/transforms'][-1][2])
    frames = {(t['parent_frame_id'], t['child_frame_id']): t for t in tf['transforms']}
    assert set(frames) == {('world', 'plate'), ('plate', 'ball')}
    q = frames[('world', 'plate')]['rotation']
    tx, ty = joints.position
    a, b = tx / 2, ty / 2
    expected = (math.sin(a) * math.cos(b), math.cos(a) * math.sin(b), math.sin(a) * math.sin(b))
    assert (q.get('x', 0.0), q.get('y', 0.0), q.get('z', 0.0)) == pytest.approx(expected, abs=2e-3)


GOAL_A = (-0.03, 0.04)
GOAL_PARAMS = ('trajectory', 'target_x', 'target_y')
GOAL_B = (0.05, 0.02)


def test_a_goal_moves_the_ball_and_bad_input_changes_nothing(steer_run):
    async def session():
        client = await connect(steer_run.url, {'/ball/state'})
        await client.subscribe(['/ball/state'])
        advertise = [
            {'id': 1, 'topic': '/reference/goal', 'encoding': 'cdr', 'schemaName': 'geometry_msgs/msg/PointStamped'},
            {'id': 2, 'topic': '/reference/goal', 'encoding': 'json', 'schemaName': 'geometry_msgs/msg/PointStamped'},
            {'id': 3, 'topic': '/plate/effort_command', 'encoding': 'cdr', 'schemaName': 'sensor_msgs/msg/JointState'},
        ]
        await client.ws.send(json.dumps({'op': 'advertise', 'channels': advertise}))
        await client.collect(0.5)

        def data(channel: int, payload: bytes) -> bytes:
            return b'\x01' + struct.pack('<I', channel) + payload

        await client.ws.send(data(1, cdr.encode_point_stamped(0, 'plate', (*GOAL_A, 0.0))))
        at_a = await settle_at(client, GOAL_A, 12.0)
        # the reference's parameters read the goal (a client's parameter panel shows it)
        shown = await client.parameters('getParameters', parameterNames=[f'/reference.{n}' for n in GOAL_PARAMS])
        # now what must change nothing: malformed CDR, a NaN, a goal off the plate, a wrong topic,
        # an unadvertised channel, a text frame that is not JSON
        for frame in (
            data(1, b'\x00\x01\x00\x00' + b'\xff' * 12),
            data(1, cdr.encode_point_stamped(0, 'plate', (math.nan, 0.0, 0.0))),
            data(2, b'{"point": {"x": 0.4, "y": 0.0, "z": 0.0}}'),
            data(2, b'{"point": {"x": "left", "y": 0}}'),
            data(2, b'{"pnt": {}}'),
            data(3, cdr.encode_joint_state(0, '', ['plate_y'], effort=[1.0])),
            data(9, cdr.encode_point_stamped(0, 'plate', (0.1, 0.1, 0.0))),
        ):
            await client.ws.send(frame)
        await client.ws.send('{not json')
        still = await settle_at(client, GOAL_A, 3.0, hold=2.5)
        await client.ws.send(
            data(2, json.dumps({'header': {}, 'point': {'x': GOAL_B[0], 'y': GOAL_B[1], 'z': 0}}).encode())
        )
        at_b = await settle_at(client, GOAL_B, 12.0)
        await client.ws.close()
        return client, at_a, shown, still, at_b

    try:
        client, at_a, shown, still, at_b = asyncio.run(session())
    except AssertionError as exc:  # the ball did not settle: why the loop failed, from the controllers
        raise AssertionError(f'{exc}; zero-torque answers: {steer_run.zero_torque()[:20]}') from None
    print(
        f'goal A {GOAL_A}: ball at {at_a}, parameters {shown}; after the bad input {still}; goal B {GOAL_B}: at {at_b}'
    )
    assert shown == pytest.approx(
        {'/reference.trajectory': 'fixed', '/reference.target_x': GOAL_A[0], '/reference.target_y': GOAL_A[1]}
    )
    log = steer_run.log('viewer')
    assert log.count('from a client, published on /reference/goal') == 2, log[-3000:]
    for reason in (
        'malformed',
        'not finite',
        'off the plate',
        'must be numbers',
        'refused channel',
        'never advertised',
    ):
        assert reason in log, (reason, log[-3000:])
    assert any('off the plate' in s['message'] for s in client.statuses)
    # the reference node saw exactly the two good goals
    assert steer_run.log('reference').count('retargeted to') == 2


GOAL_C = (-0.04, -0.02)
SWITCH = [
    {'name': '/reference.trajectory', 'value': 'circle'},
    {'name': '/reference.radius', 'value': 0.04},
    {'name': '/reference.omega', 'value': 1.0},
]


def test_parameters_retarget_the_reference_and_bad_ones_change_nothing(steer_run):
    async def session():
        client = await connect(steer_run.url, {'/ball/state'})
        assert 'parameters' in client.info['capabilities']
        await client.subscribe(['/ball/state'])
        names = ['/reference.trajectory', '/reference.target_x', '/reference.blend_s', '/sim.duration']
        before = await client.parameters('getParameters', parameterNames=names)
        everything = await client.parameters('getParameters', parameterNames=[])
        changed = await client.parameters(
            'setParameters',
            parameters=[
                {'name': '/reference.target_x', 'value': GOAL_C[0]},
                {'name': '/reference.target_y', 'value': GOAL_C[1]},
                {'name': '/reference.blend_s', 'value': 1},  # a double sent as a whole number
            ],
        )
        at_c = await settle_at(client, GOAL_C, 12.0)
        refused = await client.parameters(
            'setParameters',
            parameters=[
                {'name': '/reference.target_x', 'value': 0.5},  # out of its range: the reference refuses it
                {'name': '/sim.duration', 'value': 1.0},  # not offered
            ],
        )
        still = await settle_at(client, GOAL_C, 3.0, hold=2.5)
        # a switch of kind with its options, one setParameters: one blend into the circle
        await client.subscribe(['/reference/x', '/reference/y'])
        across = await client.collect(0.5)  # at C, before the switch
        switched = await client.parameters('setParameters', parameters=SWITCH)
        for topic, got in (await client.collect(2.0)).items():  # the blend (blend_s 1 s) and after it
            across.setdefault(topic, []).extend(got)
        await client.ws.close()
        return client, before, everything, changed, at_c, refused, still, switched, across

    try:
        client, before, everything, changed, at_c, refused, still, switched, across = asyncio.run(session())
    except AssertionError as exc:
        raise AssertionError(f'{exc}; zero-torque answers: {steer_run.zero_torque()[:20]}') from None
    print(f'parameters before {before}; set {changed}: ball at {at_c}; after the refused ones {refused}: {still}')
    # only the reference's trajectory parameters are offered (the sim's is left out)
    assert set(before) == {'/reference.trajectory', '/reference.target_x', '/reference.blend_s'}
    assert before['/reference.trajectory'] in ('fixed', 'circle', 'figure8', 'square', 'wander')
    assert before['/reference.blend_s'] == pytest.approx(1.0)
    assert {'/reference.trajectory', '/reference.radius', '/reference.blend_s'} <= set(everything)
    assert all(name.startswith('/reference.') for name in everything)
    assert changed == pytest.approx(
        {'/reference.target_x': GOAL_C[0], '/reference.target_y': GOAL_C[1], '/reference.blend_s': 1.0}
    )
    assert refused == pytest.approx({'/reference.target_x': GOAL_C[0]})
    log = steer_run.log('viewer')
    assert "parameter '/sim.duration' refused" in log
    assert 'reference refused target_x = 0.5: Parameter target_x out of range' in log, log[-2000:]
    assert any('refused target_x' in s['message'] for s in client.statuses)
    # the switch: one retarget with the kind and its options together (set atomically)
    assert switched == pytest.approx({p['name']: p['value'] for p in SWITCH})
    retargets = [line for line in steer_run.log('reference').splitlines() if 'retargeted to' in line]
    assert "'trajectory': 'circle'" in retargets[-1] and "'radius': 0.04" in retargets[-1], retargets[-2:]
    assert "'trajectory': 'circle'" not in retargets[-2], retargets[-2:]  # no half-switch before it
    # blended, not stepped: from the fixed point C into the circle (which starts at (0, R)), the
    # reference's position and velocity change by at most a blend's step between 10 ms stamps
    # (a step would jump 50 mm at once)
    series = {}
    for axis, start in (('x', GOAL_C[0]), ('y', GOAL_C[1])):
        stacks = (cdr.decode_joint_state(p) for _, _, p in across[f'/reference/{axis}'])
        series[axis] = dict(sorted((m.stamp_ns, m.position) for m in stacks))
        values = list(series[axis].values())
        assert len(values) >= 150, len(values)
        assert values[0][:2] == pytest.approx((start, 0.0), abs=1e-6)  # at C, at rest, before it
        steps = [abs(b[0] - a[0]) for a, b in zip(values, values[1:], strict=False)]
        dv = [abs(b[1] - a[1]) for a, b in zip(values, values[1:], strict=False)]
        assert max(steps) < 0.003 and max(dv) < 0.02, (axis, max(steps), max(dv))
    # and it ends on the circle of radius 0.04 about the centre (x = R sin wt, y = R cos wt)
    stamp = max(set(series['x']) & set(series['y']))
    assert math.hypot(series['x'][stamp][0], series['y'][stamp][0]) == pytest.approx(0.04, abs=1e-5)


def thread_policies(pid: int) -> dict[str, set[int]]:
    """{thread name: its scheduling policies} of a process (/proc: stat's field 41)."""
    out: dict[str, set[int]] = {}
    for task in Path(f'/proc/{pid}/task').iterdir():
        try:
            name = (task / 'comm').read_text().strip()
            policy = int(stat_fields(task / 'stat')[38])
        except (OSError, IndexError, ValueError):
            continue  # a thread that ended meanwhile
        out.setdefault(name, set()).add(policy)
    return out


def test_the_viewer_runs_in_the_recorders_process_and_idles_only_its_own_threads(steer_run):
    """One process for the recorder and the viewer (ballplate_bringup.observers): the viewer's
    readers share the recorder's DDS participant, so it adds no datagram per sample. Its threads
    (its executor's, the WebSocket server's) are idle-scheduled; the recorder's DDS threads are
    not (an idle receive thread would hold the writers pushing to it)."""
    pids = dict(line.split() for line in (steer_run.out / 'logs' / 'pids').read_text().splitlines() if line.strip())
    assert 'viewer' not in pids and 'recorder' in pids
    assert 'viewer: serving ws://' in steer_run.log('recorder')
    policies = thread_policies(int(pids['recorder']))
    idle = {name for name, kinds in policies.items() if os.SCHED_IDLE in kinds}
    dds = {name: kinds for name, kinds in policies.items() if name.startswith('dds.')}
    assert dds and all(os.SCHED_IDLE not in kinds for kinds in dds.values()), policies
    assert any(name.startswith('tokio') for name in idle), policies  # the server's threads
    main = int(stat_fields(Path(f'/proc/{pids["recorder"]}/stat'))[38])
    assert main != os.SCHED_IDLE  # the recorder's own thread


def test_the_run_ends_cleanly_with_the_viewer(steer_run):
    code, text = steer_run.finish()
    assert code == 0, text[-3000:]
    assert 'run complete' in text
    print('zero-torque answers of the steer run:', steer_run.zero_torque())


CAMERA = {'/viewer/detection', '/vision/ball/state', '/camera/camera_info'}


def test_without_steer_no_client_can_publish_and_the_camera_is_drawn(tmp_path):
    """A --view run (no steering) with the camera beside the loop (--camera-open-loop): a client's
    goal goes nowhere; the scene has the camera's frustum in its frame, 0.48 m above the pivot,
    and the detection drawn on the image is where the vision node's estimate projects (by hand,
    level-plate pinhole: u = f x / (0.48 - r) + 160, within the tilt's few pixels), stamped with
    the estimate's (the frame's) stamp."""
    run = start(tmp_path, '--view', '--camera-open-loop', duration=12.0)
    try:

        async def session():
            client = await connect(run.url, {'/ball/state', *CAMERA, *SCENE})
            assert 'clientPublish' not in client.info['capabilities']
            assert 'parameters' not in client.info['capabilities']
            await client.subscribe(['/ball/state', *sorted(CAMERA), *sorted(SCENE)])
            advertise = [
                {'id': 1, 'topic': '/reference/goal', 'encoding': 'cdr', 'schemaName': 'geometry_msgs/msg/PointStamped'}
            ]
            await client.ws.send(json.dumps({'op': 'advertise', 'channels': advertise}))
            await client.ws.send(
                b'\x01' + struct.pack('<I', 1) + cdr.encode_point_stamped(0, 'plate', (-0.05, 0.05, 0.0))
            )
            await client.flowing({'/viewer/detection', '/vision/ball/state'})
            got = await client.collect(4.0)
            await client.ws.close()
            return client, got

        client, got = asyncio.run(session())
        last = ball_position(client, got['/ball/state'][-1][2])
        assert math.dist(last, (-0.05, 0.05)) > 0.05  # it went nowhere near the goal
    finally:
        code, text = run.finish()
    assert code == 0, text[-3000:]
    assert 'retargeted' not in run.log('reference')
    assert 'published on /reference/goal' not in run.log('viewer')
    # the camera the simulator renders is the viewer's nominal one: f = 320 px, 320x240
    info = client.decode('/camera/camera_info', got['/camera/camera_info'][-1][2])
    assert (info.width, info.height, info.k[0], info.k[2]) == (320, 240, 320.0, 159.5)
    scene = client.decode('/viewer/scene', got['/viewer/scene'][-1][2])
    frustum = {e['id']: e for e in scene['entities']}['camera_frustum']
    assert frustum['frame_id'] == 'camera_optical' and len(frustum['lines']) == 5
    tf = client.decode('/viewer/transforms', got['/viewer/transforms'][-1][2])
    camera = {t['child_frame_id']: t for t in tf['transforms']}['camera_optical']
    assert camera['parent_frame_id'] == 'world' and camera['translation'].get('z') == pytest.approx(0.48)
    # the detection: each annotation at the estimate of its stamp
    estimates = {}
    for _, _, payload in got['/vision/ball/state']:
        odom = cdr.decode_odometry(payload)
        estimates[odom.stamp_ns] = odom.position
    matched = 0
    for _, _, payload in got['/viewer/detection']:
        ann = client.decode('/viewer/detection', payload)
        circle = ann['circles'][0]
        stamp = circle['timestamp'].get('seconds', 0) * 10**9 + circle['timestamp'].get('nanos', 0)  # protobuf's
        if stamp not in estimates:
            continue
        x, y, z = estimates[stamp]
        u, v = 320.0 * x / (0.48 - z) + 160.0, -320.0 * y / (0.48 - z) + 120.0
        centre = circle['position']
        assert math.dist((centre.get('x', 0.0), centre.get('y', 0.0)), (u, v)) < 3.0, (circle, u, v)
        assert circle['diameter'] == pytest.approx(2 * 320.0 * z / (0.48 - z), rel=0.05)
        matched += 1
    assert matched >= 0.9 * SCENE_HZ * 4.0 * 0.8, (matched, len(got['/viewer/detection']))


def test_hw_emulated_view_serves_the_rig(tmp_path):
    """hw.sh --emulated --view: the driver's joint states and the emulated camera's ball state
    reach the client as the recorder received them, and the scene is drawn. The emulated bus
    itself stalls up to ~90 ms on a loaded machine (graphs.py: the emulator shares a process with
    the plate), so its 100 Hz dropped to 90.5 Hz over 4 s once: the client is held to what the
    bag holds over the same 4 s (by the viewer's log times), not to the nominal rate."""
    from mcap.reader import make_reader

    run = start(tmp_path, '--emulated', '--view', duration=15.0, script=HW_SH)
    topics = ('/ball/state', '/plate/joint_states')
    try:

        async def session():
            client = await connect(run.url, {*topics, '/viewer/scene'})
            await client.subscribe([*topics, '/viewer/scene'])
            await client.flowing({*topics, '/viewer/scene'})
            await client.collect(1.0)
            got = await client.collect(4.0)
            await client.ws.close()
            return client, got

        client, got = asyncio.run(session())
    finally:
        code, text = run.finish()
    assert code == 0, text[-3000:]
    first = max(got[t][0][1] for t in topics)  # the viewer's log times (ns, wall clock)
    last = min(got[t][-1][1] for t in topics)
    assert last - first > 3e9
    served = {t: sum(first <= m[1] <= last for m in got[t]) for t in topics}
    recorded = dict.fromkeys(topics, 0)
    with open(run.out / 'run.mcap', 'rb') as stream:
        for _, channel, message in make_reader(stream).iter_messages(topics=list(topics)):
            recorded[channel.topic] += first <= message.log_time <= last
    span = (last - first) / 1e9
    rates = {t: served[t] / span for t in topics} | {'/viewer/scene': len(got['/viewer/scene']) / 4.0}
    print(
        'hw.sh --emulated --view, rates seen by the client, Hz:',
        rates,
        '; recorded:',
        {t: recorded[t] / span for t in topics},
    )
    for t in topics:
        assert served[t] >= 0.95 * recorded[t] and served[t] / span >= 0.8 * RATE_HZ, (t, served, recorded, span)
    assert rates['/viewer/scene'] >= 0.9 * SCENE_HZ, rates
    joints = client.decode('/plate/joint_states', got['/plate/joint_states'][-1][2])
    assert list(joints.name) == ['plate_x', 'plate_y']


def test_lockstep_with_a_watching_client_is_the_same_run(tmp_path):
    """In lockstep the viewer (a client watching every channel) changes nothing: the run's
    metrics are those of the same run without it, the headless runner's (the simulator never
    waits for the viewer).
    60 simulated seconds: a lockstep run is 3-5x real time on an idle machine and does not wait
    for the viewer, and a 6 s run ended before the client had subscribed in 3 runs of 3 (a 20 s
    one in 1 of 5)."""
    run = start(tmp_path / 'viewed', '--view', '--seed', '3', duration=60.0, realtime=False)
    try:

        async def session():
            client = await connect(run.url, {'/plate/joint_states'})
            await client.subscribe(sorted(client.channels))
            return await client.collect(3.0)

        got = asyncio.run(session())
    finally:
        code, text = run.finish()
    assert code == 0, text[-3000:]
    assert got.get('/plate/joint_states'), sorted(got)
    # the same run without the graph: the headless runner, which the lockstep graph equals within
    # 1 % (tests/test_graph.py::test_lockstep_metrics_equal_the_headless_runner)
    import sys

    plain = subprocess.run(
        [sys.executable, '-m', 'ballplate_bringup.experiment', 'stabilize', '--controller', 'aflnn']
        + ['--duration', '60', '--seed', '3', '--json', '--quiet'],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert plain.returncode == 0, plain.stdout + plain.stderr
    viewed = json.loads((run.out / 'metrics.json').read_text())
    reference = json.loads(plain.stdout.strip().splitlines()[-1])
    print('lockstep metrics with the viewer', {k: viewed[k] for k in ('rms_tracking_m', 'steady_state_error_m')})
    # 1 % of the run's RMS (the step's transient, millimetres); the offset at rest is micrometres,
    # where two lockstep runs of this graph differ by themselves (seen: 2.4 vs 17.8 um), so 20 um
    for key in ('steady_state_error_m', 'rms_tracking_m'):
        assert viewed[key] == pytest.approx(reference[key], rel=0.01, abs=2e-5), key


def _viewer(*ros_args: str) -> subprocess.CompletedProcess:
    import sys

    return subprocess.run(
        [sys.executable, '-m', 'ballplate_bringup.viewer_node', '--ros-args', *ros_args],
        env=graph_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_a_port_in_use_is_an_error_at_start():
    import socket

    with socket.socket() as taken:
        taken.bind(('127.0.0.1', 0))
        taken.listen()
        port = taken.getsockname()[1]
        proc = _viewer('-p', f'port:={port}')
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert f'viewer: error: cannot serve on 127.0.0.1:{port}' in proc.stderr, proc.stderr


def test_an_unknown_parameter_is_an_error_at_start():
    proc = _viewer('-p', 'port:=0', '-p', 'allow_client_publishing:=true')
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "unknown parameter 'allow_client_publishing'" in proc.stderr and 'allow_client_publish' in proc.stderr
