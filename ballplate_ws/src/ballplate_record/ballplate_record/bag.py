"""Loading a recorded run (MCAP) into numpy arrays; pure (mcap + mcap_ros2, no rclpy).

The file is read with ``mcap_records.read_records`` (read-only, record by record), so a file cut
short by a crash (SIGKILL, power loss) loads every complete record before the cut and
:class:`RunData` says ``truncated=True``; a chunk that does not decompress or fails its CRC is
skipped and listed (``RunData.lost_chunks``: its time range and messages per topic); every other
chunk is read.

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

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap_ros2.decoder import DecoderFactory

from ballplate_common import interfaces as itf
from ballplate_common.cdr import header_stamp_ns
from ballplate_common.interfaces import (
    INTERNALS_NAMES,
    JOINT_X,
    JOINT_Y,
    REFERENCE_NAMES,
    TOPIC_BALL_STATE,
    TOPIC_EFFORT_COMMAND,
    TOPIC_GROUND_TRUTH,
    TOPIC_JOINT_STATES,
    TOPIC_VISION_ESTIMATE,
)

from .mcap_records import BagError, read_records

TOPIC_REFERENCE = {a: itf.TOPIC_REFERENCE.format(axis=a) for a in itf.AXES}
TOPIC_INTERNALS = {a: itf.TOPIC_INTERNALS.format(axis=a) for a in itf.AXES}
#: what an analysis of a closed-loop run needs; the rest is optional
REQUIRED_TOPICS = (TOPIC_BALL_STATE,)
KNOWN_TOPICS = (
    TOPIC_BALL_STATE,
    TOPIC_GROUND_TRUTH,
    TOPIC_VISION_ESTIMATE,
    TOPIC_JOINT_STATES,
    TOPIC_EFFORT_COMMAND,
    *TOPIC_REFERENCE.values(),
    *TOPIC_INTERNALS.values(),
)

#: loaded when present, not listed as missing: only camera open-loop runs have them
UNREPORTED_TOPICS = (TOPIC_VISION_ESTIMATE,)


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
    topics: dict[str, int]  #: recorded topic (as in the file) -> message count
    series: dict[str, Series]  #: contract topic name -> data
    metadata: dict[str, dict[str, str]]
    truncated: bool
    missing: list[str]  #: contract topics the file does not have
    origin_ns: int = 0  #: every Series.t is seconds since this (ns, file clock)
    #: chunks that could not be read: {'from_ns', 'to_ns' (log time), 'messages': {topic: n},
    #: 'error'}
    lost_chunks: list[dict] = field(default_factory=list)
    unknown_channel_messages: int = 0
    #: header stamps (ns) of the camera topics in the file, for the frame check
    stamps: dict[str, np.ndarray] = field(default_factory=dict)

    def get(self, topic: str) -> Series | None:
        return self.series.get(topic)

    def describe_missing(self) -> str:
        if not self.missing:
            return ''
        return f'{self.path}: no messages on {", ".join(self.missing)}' + (
            ' (file truncated)' if self.truncated else ''
        )


def _match_topic(recorded: str, contract: Iterable[str]) -> str | None:
    """The contract name a recorded topic is (exact '/name', or '/<ns>/name'); the longest match
    wins, so /ground_truth/ball/state is not taken for ball/state in a namespace."""
    for name in sorted(contract, key=len, reverse=True):
        if recorded == '/' + name or recorded == name or recorded.endswith('/' + name):
            return name
    return None


def contract_topic(recorded: str) -> str | None:
    """The contract topic (KNOWN_TOPICS) a recorded topic name is, or None."""
    return _match_topic(recorded, KNOWN_TOPICS)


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
    decoders: dict[int, Callable[[bytes], Any]] = {}  #: channel id -> CDR bytes to a message
    rows: dict[str, dict[str, list]] = {}
    counts: dict[str, int] = {}

    def add(name: str, t: float, **vals) -> None:
        store = rows.setdefault(name, {'t': []})
        store['t'].append(t)
        for k, v in vals.items():
            store.setdefault(k, []).append(v)

    stamps: dict[str, list[int]] = {}
    for channel, message in messages:
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        if _match_topic(channel.topic, FRAME_TOPICS) is not None:
            stamp = header_stamp_ns(message.data)
            stamps.setdefault(channel.topic, []).append(message.log_time if stamp is None else stamp)
        name = _match_topic(channel.topic, KNOWN_TOPICS)
        if name is None:
            continue
        decode = decoders.get(channel.id)
        if decode is None:
            decode = factory.decoder_for(channel.message_encoding, raw.schemas.get(channel.schema_id))
            if decode is None:
                raise BagError(f'{path}: cannot decode {channel.topic} (encoding {channel.message_encoding!r})')
            decoders[channel.id] = decode
        msg = decode(message.data)
        log_t = message.log_time
        if name in (TOPIC_BALL_STATE, TOPIC_GROUND_TRUTH, TOPIC_VISION_ESTIMATE):
            pos, vel = msg.pose.pose.position, msg.twist.twist.linear
            add(name, _stamp_ns(msg), p=[pos.x, pos.y], v=[vel.x, vel.y], log_t=log_t)
        elif name == TOPIC_JOINT_STATES:
            joints = (JOINT_X, JOINT_Y)
            add(
                name,
                _stamp_ns(msg),
                theta=_joint_values(msg, joints, 'position'),
                omega=_joint_values(msg, joints, 'velocity'),
                effort=_joint_values(msg, joints, 'effort'),
                log_t=log_t,
            )
        elif name == TOPIC_EFFORT_COMMAND:
            for joint, tau in zip(msg.name, msg.effort, strict=False):
                add(f'{name}:{joint}', _stamp_ns(msg), effort=float(tau), log_t=log_t)
        elif name in TOPIC_REFERENCE.values():
            if tuple(msg.name) != REFERENCE_NAMES or len(msg.position) != len(REFERENCE_NAMES):
                raise BagError(
                    f'{path}: {channel.topic} is not a reference stack (names '
                    f'{list(msg.name)}, expected {list(REFERENCE_NAMES)})'
                )
            add(name, _stamp_ns(msg), derivatives=[float(v) for v in msg.position], log_t=log_t)
        elif name in TOPIC_INTERNALS.values():
            add(
                name,
                _stamp_ns(msg),
                log_t=log_t,
                **dict(zip(INTERNALS_NAMES, _joint_values(msg, INTERNALS_NAMES, 'position'), strict=True)),
            )

    # times stay integer ns until the origin is subtracted, so float seconds keep ns resolution
    origin = min((min(store['t']) for store in rows.values()), default=0)
    series = {}
    for name, store in rows.items():
        t = (np.asarray(store.pop('t'), dtype=np.int64) - origin) * 1e-9
        values = {
            k: (np.asarray(v, dtype=np.int64) - origin) * 1e-9 if k == 'log_t' else np.asarray(v, dtype=float)
            for k, v in store.items()
        }
        series[name] = Series(t, values)
    present = {n.split(':')[0] for n in series}
    missing = [n for n in KNOWN_TOPICS if n not in present and n not in UNREPORTED_TOPICS]
    lost = []
    for chunk in raw.lost_chunks:
        lost.append(
            {
                'from_ns': chunk.start_ns,
                'to_ns': chunk.end_ns,
                'messages': {
                    (raw.channels[c].topic if c in raw.channels else f'channel {c}'): n
                    for c, n in sorted(chunk.messages.items())
                },
                'error': chunk.error,
                'offset': chunk.offset,
            }
        )
    return RunData(
        path=path,
        topics=counts,
        series=series,
        metadata=raw.metadata,
        truncated=raw.truncated,
        missing=missing,
        origin_ns=int(origin),
        lost_chunks=lost,
        unknown_channel_messages=raw.unknown_channel_messages,
        stamps={t: np.asarray(v, dtype=np.int64) for t, v in stamps.items()},
    )


# ----------------------------------------------------------------------------- stream checks
#: fixed-rate streams whose every message the analysis accounts for (frames and their info)
FRAME_TOPICS = (itf.TOPIC_IMAGE, itf.TOPIC_CAMERA_INFO)


def frame_check(stamps_ns: np.ndarray, rate_hz: float | None = None) -> dict[str, Any]:
    """Frames expected from the stamps of a fixed-rate stream against those recorded, and the
    gaps: ``{'recorded', 'expected', 'missing', 'period_s', 'gaps': [[after_s, before_s, n]]}``
    (times in s of the stamps, absolute; the caller shifts them).

    Each interval is a whole number k_i >= 1 of periods, k_i = round(interval / period); the
    period is 1/rate_hz, else the one that makes the k_i add up to the run's span (from the
    median interval, three rounds: frames on a 1 ms plant grid come 8 and 9 ms apart at 120 Hz,
    so the median alone is 4 % off, and a real-time timer's stamps jitter). An interval of
    k_i > 1 is a gap of k_i - 1 frames. Repeated stamps (re-sent frames) count once. Right while
    each interval is within half a period of a whole number of periods (stamps jittering by
    less than a quarter period).
    """
    t = np.unique(np.asarray(stamps_ns, dtype=np.int64))
    out: dict[str, Any] = {'recorded': int(t.size), 'expected': int(t.size), 'missing': 0, 'period_s': None, 'gaps': []}
    if t.size < 3:
        return out
    dt = np.diff(t).astype(float)
    if rate_hz:
        period = 1e9 / float(rate_hz)
    else:
        period = float(np.median(dt))
        for _ in range(3):
            period = float(dt.sum() / np.maximum(1.0, np.round(dt / period)).sum())
    k = np.maximum(1, np.round(dt / period)).astype(int)
    gaps = [[float(t[i]) * 1e-9, float(t[i + 1]) * 1e-9, int(k[i] - 1)] for i in np.flatnonzero(k > 1)]
    expected = int(k.sum()) + 1
    out.update(expected=expected, missing=expected - int(t.size), period_s=period * 1e-9, gaps=gaps)
    return out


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
    for _ in records:  # no message is wanted: this only collects schemas and channels
        pass
    problems = []
    for channel in raw.channels.values():
        name = _match_topic(channel.topic, KNOWN_TOPICS)
        if name is None:
            continue
        schema = raw.schemas.get(channel.schema_id)
        expected = CONTRACT_TYPES[name]
        if channel.message_encoding != 'cdr':
            problems.append(
                f'{channel.topic}: message encoding {channel.message_encoding!r}, expected cdr ({expected})'
            )
        elif schema is None or schema.encoding != 'ros2msg':
            problems.append(
                f'{channel.topic}: schema '
                + ('missing' if schema is None else f'encoding {schema.encoding!r}')
                + f', expected ros2msg {expected}'
            )
        elif schema.name not in (expected, expected.replace('/msg/', '/')):
            problems.append(f'{channel.topic}: type {schema.name}, expected {expected}')
    return problems
