"""Loading a recorded run (MCAP) into numpy arrays; pure (mcap + mcap_ros2, no rclpy).

The file is opened read-only and scanned record by record, so a file cut short by a crash
(SIGKILL, power loss) yields every complete record before the cut: :func:`read_records` stops at
the last whole record instead of failing, and :class:`RunData` says ``truncated=True``.

Topic layouts read here (the contract; see docs/recording.md):

- ``ball/state``, ``ground_truth/ball/state``, ``vision/ball/state``: nav_msgs/Odometry, pose.pose.position x/y (m),
  twist.twist.linear x/y (m/s); time = header stamp (sample time).
- ``plate/joint_states``: sensor_msgs/JointState, joints ``plate_x``/``plate_y`` by name:
  position (rad), velocity (rad/s), effort (N m); time = header stamp.
- ``plate/effort_command``: sensor_msgs/JointState, one joint per message, ``effort`` (N m);
  time = header stamp.
- ``reference/x``, ``reference/y``: sensor_msgs/JointState, ``name`` == REFERENCE_NAMES and
  ``position`` = [x_d, x_d', x_d'', x_d''', x_d'''']; time = header stamp.
- ``controller/x/internals``, ``controller/y/internals``: sensor_msgs/JointState whose ``name``
  lists INTERNALS_NAMES and ``position`` holds their values; time = header stamp.
"""
from __future__ import annotations

import io
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Channel, Message, Metadata, Schema, Statistics
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory

from ballplate_common import interfaces as itf
from ballplate_common.interfaces import (INTERNALS_NAMES, JOINT_X, JOINT_Y, REFERENCE_NAMES,
                                         TOPIC_BALL_STATE, TOPIC_EFFORT_COMMAND, TOPIC_GROUND_TRUTH,
                                         TOPIC_JOINT_STATES, TOPIC_VISION_ESTIMATE)

TOPIC_REFERENCE = {a: itf.TOPIC_REFERENCE.format(axis=a) for a in itf.AXES}
TOPIC_INTERNALS = {a: itf.TOPIC_INTERNALS.format(axis=a) for a in itf.AXES}
#: what an analysis of a closed-loop run needs; the rest is optional
REQUIRED_TOPICS = (TOPIC_BALL_STATE,)
KNOWN_TOPICS = (TOPIC_BALL_STATE, TOPIC_GROUND_TRUTH, TOPIC_VISION_ESTIMATE, TOPIC_JOINT_STATES,
                TOPIC_EFFORT_COMMAND, *TOPIC_REFERENCE.values(), *TOPIC_INTERNALS.values())

#: loaded when present, not listed as missing: only camera open-loop runs have them
UNREPORTED_TOPICS = (TOPIC_VISION_ESTIMATE,)

MAGIC = b'\x89MCAP0\r\n'


class BagError(RuntimeError):
    pass


# ----------------------------------------------------------------------------- raw records
class _Bounded(io.RawIOBase):
    """A read-only view of the first `end` bytes of a file."""

    def __init__(self, f, end: int):
        self._f, self._left = f, end

    def readable(self) -> bool:
        return True

    def readinto(self, buf) -> int:
        n = min(len(buf), self._left)
        if n <= 0:
            return 0
        data = self._f.read(n)
        buf[:len(data)] = data
        self._left -= len(data)
        return len(data)


def complete_prefix(f) -> tuple[int, bool]:
    """(byte length of the header magic + whole records, True if the file ends with a footer).

    Walks the 9-byte record headers (opcode u8, length u64) without reading bodies.
    """
    f.seek(0, io.SEEK_END)
    size = f.tell()
    f.seek(0)
    if f.read(8) != MAGIC:
        raise BagError('not an MCAP file (bad magic)')
    offset = 8
    while offset + 9 <= size:
        f.seek(offset)
        opcode, length = struct.unpack('<BQ', f.read(9))
        end = offset + 9 + length
        if end > size:
            break
        offset = end
        if opcode == Opcode.FOOTER:
            f.seek(0)
            return size, True
    f.seek(0)
    return offset, False


@dataclass
class RawBag:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    statistics: Statistics | None = None
    truncated: bool = False


def read_records(path: str | Path, topics: Iterable[str] | None = None
                 ) -> tuple[RawBag, Iterator[tuple[Channel, Message]]]:
    """Open `path` read-only; return the bag's bookkeeping and an iterator of (channel, message).

    Messages come in file order (chunks are time-ordered as the recorder writes them). The
    iterator must be consumed before ``raw.statistics`` is filled in.
    """
    wanted = None if topics is None else set(topics)
    raw = RawBag()
    f = open(path, 'rb')
    end, complete = complete_prefix(f)
    raw.truncated = not complete
    reader = StreamReader(io.BufferedReader(_Bounded(f, end)) if not complete else f,
                          skip_magic=False)

    def iterate():
        try:
            for record in reader.records:
                if isinstance(record, Message):
                    channel = raw.channels.get(record.channel_id)
                    if channel is not None and (wanted is None or channel.topic in wanted):
                        yield channel, record
                elif isinstance(record, Channel):
                    raw.channels[record.id] = record
                elif isinstance(record, Schema):
                    raw.schemas[record.id] = record
                elif isinstance(record, Metadata):
                    raw.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Statistics):
                    raw.statistics = record
        except EndOfFile:
            if complete:
                raise BagError(f'{path}: ends before its footer although it has one')
        finally:
            f.close()

    return raw, iterate()


# ----------------------------------------------------------------------------- typed arrays
@dataclass
class Series:
    """One topic's samples: t (s since RunData.origin_ns on the topic's time base), plus named
    (N,) or (N, k) arrays (``log_t``: receive time, same origin)."""
    t: np.ndarray
    values: dict[str, np.ndarray]

    def __getitem__(self, key: str) -> np.ndarray:
        return self.values[key]

    def __len__(self) -> int:
        return int(self.t.size)


@dataclass
class RunData:
    path: Path
    topics: dict[str, int]                  #: recorded topic (as in the file) -> message count
    series: dict[str, Series]               #: contract topic name -> data
    metadata: dict[str, dict[str, str]]
    truncated: bool
    missing: list[str]                      #: contract topics the file does not have
    origin_ns: int = 0                      #: every Series.t is seconds since this (ns, file clock)

    def get(self, topic: str) -> Series | None:
        return self.series.get(topic)

    def describe_missing(self) -> str:
        if not self.missing:
            return ''
        return (f'{self.path}: no messages on {", ".join(self.missing)}'
                + (' (file truncated)' if self.truncated else ''))


def _match_topic(recorded: str, contract: Iterable[str]) -> str | None:
    """The contract name a recorded topic is (exact '/name', or '/<ns>/name'); the longest match
    wins, so /ground_truth/ball/state is not taken for ball/state in a namespace."""
    for name in sorted(contract, key=len, reverse=True):
        if recorded == '/' + name or recorded == name or recorded.endswith('/' + name):
            return name
    return None


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _joint_values(msg, names: tuple[str, ...], attr: str) -> list[float]:
    values = list(getattr(msg, attr))
    out = []
    for n in names:
        if n in msg.name and msg.name.index(n) < len(values):
            out.append(float(values[msg.name.index(n)]))
        else:
            out.append(np.nan)
    return out


def load_run(path: str | Path) -> RunData:
    """Load every contract topic of a recorded run (see the module docstring for layouts)."""
    path = Path(path)
    if not path.is_file():
        raise BagError(f'{path}: no such file')
    raw, messages = read_records(path)
    factory = DecoderFactory()
    decoders: dict[int, object] = {}
    rows: dict[str, dict[str, list]] = {}
    counts: dict[str, int] = {}

    def add(name: str, t: float, **vals) -> None:
        store = rows.setdefault(name, {'t': []})
        store['t'].append(t)
        for k, v in vals.items():
            store.setdefault(k, []).append(v)

    for channel, message in messages:
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        name = _match_topic(channel.topic, KNOWN_TOPICS)
        if name is None:
            continue
        decode = decoders.get(channel.id)
        if decode is None:
            decode = factory.decoder_for(channel.message_encoding,
                                         raw.schemas.get(channel.schema_id))
            if decode is None:
                raise BagError(f'{path}: cannot decode {channel.topic} '
                               f'(encoding {channel.message_encoding!r})')
            decoders[channel.id] = decode
        msg = decode(message.data)
        log_t = message.log_time
        if name in (TOPIC_BALL_STATE, TOPIC_GROUND_TRUTH, TOPIC_VISION_ESTIMATE):
            pos, vel = msg.pose.pose.position, msg.twist.twist.linear
            add(name, _stamp_ns(msg), p=[pos.x, pos.y], v=[vel.x, vel.y], log_t=log_t)
        elif name == TOPIC_JOINT_STATES:
            joints = (JOINT_X, JOINT_Y)
            add(name, _stamp_ns(msg), theta=_joint_values(msg, joints, 'position'),
                omega=_joint_values(msg, joints, 'velocity'),
                effort=_joint_values(msg, joints, 'effort'), log_t=log_t)
        elif name == TOPIC_EFFORT_COMMAND:
            for joint, tau in zip(msg.name, msg.effort):
                add(f'{name}:{joint}', _stamp_ns(msg), effort=float(tau), log_t=log_t)
        elif name in TOPIC_REFERENCE.values():
            if tuple(msg.name) != REFERENCE_NAMES or len(msg.position) != len(REFERENCE_NAMES):
                raise BagError(f'{path}: {channel.topic} is not a reference stack (names '
                               f'{list(msg.name)}, expected {list(REFERENCE_NAMES)})')
            add(name, _stamp_ns(msg), derivatives=[float(v) for v in msg.position], log_t=log_t)
        elif name in TOPIC_INTERNALS.values():
            add(name, _stamp_ns(msg), log_t=log_t,
                **dict(zip(INTERNALS_NAMES, _joint_values(msg, INTERNALS_NAMES, 'position'))))

    # times stay integer ns until the origin is subtracted, so float seconds keep ns resolution
    origin = min((min(store['t']) for store in rows.values()), default=0)
    series = {}
    for name, store in rows.items():
        t = (np.asarray(store.pop('t'), dtype=np.int64) - origin) * 1e-9
        values = {k: (np.asarray(v, dtype=np.int64) - origin) * 1e-9 if k == 'log_t'
                  else np.asarray(v, dtype=float) for k, v in store.items()}
        series[name] = Series(t, values)
    present = {n.split(':')[0] for n in series}
    missing = [n for n in KNOWN_TOPICS if n not in present and n not in UNREPORTED_TOPICS]
    return RunData(path=path, topics=counts, series=series, metadata=raw.metadata,
                   truncated=raw.truncated, missing=missing, origin_ns=int(origin))


# ----------------------------------------------------------------------------- contract check
#: the message type each contract topic must have (docs/recording.md, "Topic layouts")
CONTRACT_TYPES = {
    TOPIC_BALL_STATE: 'nav_msgs/msg/Odometry',
    TOPIC_GROUND_TRUTH: 'nav_msgs/msg/Odometry',
    TOPIC_VISION_ESTIMATE: 'nav_msgs/msg/Odometry',
    TOPIC_JOINT_STATES: 'sensor_msgs/msg/JointState',
    TOPIC_EFFORT_COMMAND: 'sensor_msgs/msg/JointState',
    **{name: 'sensor_msgs/msg/JointState' for name in TOPIC_REFERENCE.values()},
    **{name: 'sensor_msgs/msg/JointState' for name in TOPIC_INTERNALS.values()},
}


def contract_problems(path: str | Path) -> list[str]:
    """What in the file's bookkeeping keeps :func:`load_run` from reading a contract topic: a
    foreign type, schema encoding or message encoding, named per topic ([] = none).

    Reads only schemas and channels (read-only, truncation tolerated); raises BagError for a
    file that is not MCAP.
    """
    path = Path(path)
    if not path.is_file():
        raise BagError(f'{path}: no such file')
    raw, records = read_records(path, topics=())
    for _ in records:           # no message is wanted: this only collects schemas and channels
        pass
    problems = []
    for channel in raw.channels.values():
        name = _match_topic(channel.topic, KNOWN_TOPICS)
        if name is None:
            continue
        schema = raw.schemas.get(channel.schema_id)
        expected = CONTRACT_TYPES[name]
        if channel.message_encoding != 'cdr':
            problems.append(f'{channel.topic}: message encoding {channel.message_encoding!r}, '
                            f'expected cdr ({expected})')
        elif schema is None or schema.encoding != 'ros2msg':
            problems.append(f'{channel.topic}: schema '
                            + ('missing' if schema is None else f'encoding {schema.encoding!r}')
                            + f', expected ros2msg {expected}')
        elif schema.name not in (expected, expected.replace('/msg/', '/')):
            problems.append(f'{channel.topic}: type {schema.name}, expected {expected}')
    return problems
