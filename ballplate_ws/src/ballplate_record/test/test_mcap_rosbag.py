"""The rosbag2-style MCAP writer and the recovering reader (no ROS graph)."""

import io

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Float64MultiArray, Header, String

from ballplate_common.cdr import definition_starts_with_header
from ballplate_record.mcap_records import BagError, complete_prefix, read_records
from ballplate_record.mcap_rosbag import (
    DELIMITER,
    BagWriter,
    full_message_definition,
    msg_dependencies,
    qos_profile_dict,
    qos_profiles_yaml,
)


def test_full_definition_layout_matches_rosbag2():
    text = full_message_definition('nav_msgs/msg/Odometry')
    blocks = text.split('\n' + DELIMITER)
    names = [b.splitlines()[0] for b in blocks[1:]]
    # depth first, sorted dependencies, each type once (rosbag2 message_definition_cache)
    assert names == [
        'MSG: geometry_msgs/PoseWithCovariance',
        'MSG: geometry_msgs/Pose',
        'MSG: geometry_msgs/Point',
        'MSG: geometry_msgs/Quaternion',
        'MSG: geometry_msgs/TwistWithCovariance',
        'MSG: geometry_msgs/Twist',
        'MSG: geometry_msgs/Vector3',
        'MSG: std_msgs/Header',
        'MSG: builtin_interfaces/Time',
    ]
    assert len(DELIMITER) == 81 and set(DELIMITER.strip()) == {'='}
    assert 'float64[36] covariance' in text


def test_dependencies_of_a_msg_text():
    text = '# comment\nstd_msgs/Header header\nPoint[] points\nfloat64 x 0.0\nuint8 A=1\n'
    assert msg_dependencies(text, 'geometry_msgs') == ['geometry_msgs/Point', 'std_msgs/Header']


@pytest.mark.parametrize(
    'type_name, cls, sample',
    [
        ('nav_msgs/msg/Odometry', Odometry, lambda m: setattr(m.pose.pose.position, 'x', 0.25)),
        ('sensor_msgs/msg/JointState', JointState, lambda m: m.name.append('plate_x')),
        ('std_msgs/msg/Float64MultiArray', Float64MultiArray, lambda m: m.data.append(1.5)),
    ],
)
def test_definitions_decode_rclpy_serialized_messages(type_name, cls, sample):
    msg = cls()
    sample(msg)
    decoder = DecoderFactory().decoder_for('cdr', _schema(type_name, full_message_definition(type_name)))
    decoded = decoder(serialize_message(msg))
    if cls is Odometry:
        assert decoded.pose.pose.position.x == 0.25
    elif cls is JointState:
        assert decoded.name == ['plate_x']
    else:
        assert list(decoded.data) == [1.5]


def _schema(name, text, id=1):
    from mcap.records import Schema

    return Schema(id=id, name=name, encoding='ros2msg', data=text.encode())


@pytest.mark.parametrize(
    'type_name, cls',
    [
        ('sensor_msgs/msg/JointState', JointState),
        ('nav_msgs/msg/Odometry', Odometry),
        ('sensor_msgs/msg/Image', Image),
        ('sensor_msgs/msg/CameraInfo', CameraInfo),
        ('std_msgs/msg/Float64MultiArray', Float64MultiArray),
        ('std_msgs/msg/Header', Header),
        ('std_msgs/msg/String', String),
    ],
)
def test_a_full_definition_starts_with_a_header_as_the_generated_class_says(type_name, cls):
    """What the recorder and the replay read from a schema (ballplate_common.cdr), against the
    first field of the message class rosidl generated from the same .msg."""
    first_type = next(iter(cls.get_fields_and_field_types().values()))
    assert definition_starts_with_header(type_name, full_message_definition(type_name)) == (
        first_type == 'std_msgs/Header'
    )


def test_qos_yaml_is_rosbag2_version_9_layout():
    text = qos_profiles_yaml(
        [
            qos_profile_dict(
                history='keep_last',
                depth=10,
                reliability='best_effort',
                durability='volatile',
                deadline_ns=-1,
                lifespan_ns=1_500_000_000,
                liveliness='automatic',
                liveliness_lease_duration_ns=2**63 - 1,
                avoid_ros_namespace_conventions=False,
            )
        ]
    )
    (profile,) = yaml.safe_load(text)
    assert profile['reliability'] == 'best_effort' and profile['history'] == 'keep_last'
    assert profile['lifespan'] == {'sec': 1, 'nsec': 500_000_000}
    assert profile['deadline'] == {'sec': 9223372036, 'nsec': 854775807}  # RMW_DURATION_INFINITE
    assert qos_profiles_yaml([]) == ''


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def write_bag(path, n, dt, clock=None, interval=0.5):
    clock = clock or FakeClock()
    bag = BagWriter(path, chunk_interval_s=interval, clock=clock)
    ch = bag.add_topic('/js', 'sensor_msgs/msg/JointState', full_message_definition('sensor_msgs/msg/JointState'))
    sizes = []
    for k in range(n):
        clock.now = k * dt
        msg = JointState()
        msg.position = [float(k)]
        bag.write(ch, serialize_message(msg), log_time_ns=k * 1000, sequence=k)
        sizes.append(path.stat().st_size)
    return bag, sizes


def test_chunks_close_by_age(tmp_path):
    # 1/64 s per message (exact in binary), chunks close once 0.5 s old: every 33 messages
    path = tmp_path / 'age.mcap'
    bag, _ = write_bag(path, 100, 1 / 64)
    bag.finish()
    summary = make_reader(open(path, 'rb')).get_summary()
    assert summary.statistics.message_count == 100
    # messages 0..32 (the 33rd write sees a 0.5 s old chunk and closes it), 33..65, 66..98, and
    # 99 closed by finish
    assert [c.message_end_time // 1000 - c.message_start_time // 1000 + 1 for c in summary.chunk_indexes] == [
        33,
        33,
        33,
        1,
    ]
    meta = {m.name: m.metadata for m in make_reader(open(path, 'rb')).iter_metadata()}
    assert yaml.safe_load(meta['rosbag2']['serialized_metadata'])['ros_distro']
    assert make_reader(open(path, 'rb')).get_header().profile == 'ros2'


def test_truncated_file_recovers_every_complete_chunk(tmp_path):
    path = tmp_path / 'cut.mcap'
    bag, sizes = write_bag(path, 300, 1 / 64)
    # simulate SIGKILL: the file is what was flushed; cut it at every possible point of the tail
    data = path.read_bytes()  # the open chunk (messages 297..299) is not on disk yet
    on_disk = len(data)
    for cut in sorted({on_disk, on_disk - 1, on_disk - 20, sizes[200], sizes[150] + 7}):
        part = tmp_path / f'part{cut}.mcap'
        part.write_bytes(data[:cut])
        raw, messages = read_records(part)
        got = [m.sequence for _, m in messages]
        assert raw.truncated
        assert got == list(range(len(got)))  # a prefix, no gaps
        end, _ = complete_prefix(io.BytesIO(data[:cut]))
        assert end <= cut
    raw, messages = read_records(path)
    assert len(list(messages)) == 297  # 9 closed chunks of 33
    bag.finish()
    raw, messages = read_records(path)
    assert len(list(messages)) == 300 and not raw.truncated and raw.statistics is not None


def test_not_mcap(tmp_path):
    path = tmp_path / 'x.mcap'
    path.write_bytes(b'hello world, not a bag')
    with pytest.raises(BagError, match='not an MCAP'):
        read_records(path)


def test_writer_rejects_bad_options(tmp_path):
    with pytest.raises(ValueError, match='compression'):
        BagWriter(tmp_path / 'a.mcap', compression='gzip')
    with pytest.raises(ValueError, match='chunk_interval_s'):
        BagWriter(tmp_path / 'b.mcap', chunk_interval_s=0.0)


def test_damaged_framing_before_a_readable_chunk_is_described_with_an_open_end(tmp_path):
    # 99 messages 1/64 s apart (exact in binary), chunks closing every 33 (0.5 s old)
    path = tmp_path / 'framing.mcap'
    clock = FakeClock()
    bag = BagWriter(path, chunk_interval_s=0.5, clock=clock)
    ch = bag.add_topic('/js', 'sensor_msgs/msg/JointState', full_message_definition('sensor_msgs/msg/JointState'))
    for k in range(99):
        clock.now = k / 64
        bag.write(ch, serialize_message(JointState()), log_time_ns=k * 15_625_000, sequence=k)
    bag.finish()
    chunks = make_reader(open(path, 'rb')).get_summary().chunk_indexes
    assert len(chunks) == 3
    data = bytearray(path.read_bytes())
    damaged = chunks[1].chunk_start_offset
    data[damaged] = 0xFF  # no such opcode: the reader resumes at the next chunk of the summary
    path.write_bytes(bytes(data))
    raw, messages = read_records(path)
    assert [m.sequence for _, m in messages] == list(range(33)) + list(range(66, 99))
    (lost,) = raw.lost_chunks
    # the lost range starts at the last message read, 32/64 s; the next chunk closes it, not a
    # message, so its end is unknown
    assert (lost.offset, lost.start_ns, lost.end_ns) == (damaged, 500_000_000, None)
    assert lost.length == chunks[2].chunk_start_offset - damaged
    length = int.from_bytes(data[damaged + 1 : damaged + 9], 'little')
    assert lost.describe(raw.channels) == (
        f'unreadable chunk at byte {damaged} (log time 0.500-? s; message count unknown): '
        f'damaged record framing (opcode 0xff, length {length})'
    )
