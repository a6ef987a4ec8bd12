"""What a replay publishes, read from a recorded bag: topics, their QoS, the messages (pure).

:func:`load_source` opens the bag read-only (``mcap_records.read_records``: a truncated file or a lost
chunk still gives what it holds) and returns a :class:`ReplaySource`: the selected topics, each
with the QoS its recorded publishers offered (:func:`replay_qos`) and whether its type starts
with a Header, and every message with its receive time and sample time. What to publish when is
``replay_plan``'s; the node is ``replay_node``; the command line ``replay``. No rclpy here.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from ballplate_common import cdr
from ballplate_common import interfaces as itf

from .bag import CONTRACT_TYPES, contract_topic
from .mcap_records import BagError, read_records

CLOCK_TOPIC = '/clock'
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'
HIDDEN_TOPICS = ('/rosout', '/parameter_events')
DEFAULT_STEP_TOPIC = '/' + itf.TOPIC_JOINT_STATES
DEFAULT_ANSWER_TOPIC = '/' + itf.TOPIC_EFFORT_COMMAND
_INFINITE_SEC = 9223372036  # rmw's "infinite" duration as rosbag2 writes it (sec part)
# Receive times at or after this (2001) are wall clock; before it, sim time, where a zero stamp is
# the sample at t = 0 (recorded late, its receive time can be a step later).
_WALL_CLOCK_NS = 10**18


def absolute(topic: str) -> str:
    """'ball/state' and '/ball/state' both name the recorded '/ball/state'."""
    topic = topic.strip()
    if not topic or topic == '/':
        raise ValueError('empty topic name')
    return '/' + topic.lstrip('/')


def parse_remaps(items: Iterable[str]) -> dict[str, str]:
    out = {}
    for item in items:
        src, sep, dst = item.partition(':=')
        if not sep or not src.strip() or not dst.strip():
            raise ValueError(f"remap {item!r} is not 'from:=to'")
        out[absolute(src)] = absolute(dst)
    return out


# ----------------------------------------------------------------------------- QoS
@dataclass(frozen=True)
class ReplayQos:
    """What a replay publisher offers (policy names as rmw short keys)."""

    reliability: str = 'reliable'
    durability: str = 'volatile'
    depth: int = 100
    deadline_ns: int | None = None  #: None = the rmw default (infinite)
    lifespan_ns: int | None = None
    liveliness: str | None = None
    liveliness_lease_ns: int | None = None
    avoid_ros_namespace_conventions: bool = False
    recorded: bool = True  #: False: the channel had no QoS metadata


def _duration_ns(value) -> int | None:
    if not isinstance(value, dict):
        return None
    sec, nsec = int(value.get('sec', 0)), int(value.get('nsec', 0))
    if sec >= _INFINITE_SEC or (sec == 0 and nsec == 0):
        return None
    return sec * 1_000_000_000 + nsec


def replay_qos(offered_qos_profiles: str, default_depth: int = 100) -> ReplayQos:
    """The QoS to publish a topic with, from its channel's ``offered_qos_profiles`` YAML.

    Several publishers (two controllers on one topic) may have offered different profiles: the
    replay offers the strongest reliability and durability among them (a reliable writer serves
    best-effort readers, a transient-local one volatile readers, not the other way round), the
    largest depth, and deadline/lifespan/liveliness only where every offer agreed.
    """
    text = (offered_qos_profiles or '').strip()
    if not text:
        return ReplayQos(depth=default_depth, recorded=False)
    try:
        offers = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise BagError(f'offered_qos_profiles is not YAML: {exc}') from None
    if isinstance(offers, dict):
        offers = [offers]
    if not isinstance(offers, list) or not offers or not all(isinstance(o, dict) for o in offers):
        raise BagError(f'offered_qos_profiles is not a list of profiles: {text[:80]!r}')

    def agreed(key, convert=lambda v: v):
        values = {repr(convert(o.get(key))) for o in offers}
        return convert(offers[0].get(key)) if len(values) == 1 else None

    reliability = 'reliable' if any(o.get('reliability') == 'reliable' for o in offers) else 'best_effort'
    durability = 'transient_local' if any(o.get('durability') == 'transient_local' for o in offers) else 'volatile'
    depth = max(int(o.get('depth') or 0) for o in offers) or default_depth
    liveliness = agreed('liveliness')
    return ReplayQos(
        reliability=reliability,
        durability=durability,
        depth=depth,
        deadline_ns=agreed('deadline', _duration_ns),
        lifespan_ns=agreed('lifespan', _duration_ns),
        liveliness=liveliness if liveliness in ('automatic', 'manual_by_topic') else None,
        liveliness_lease_ns=agreed('liveliness_lease_duration', _duration_ns),
        avoid_ros_namespace_conventions=bool(agreed('avoid_ros_namespace_conventions')),
    )


# ----------------------------------------------------------------------------- reading
@dataclass(frozen=True)
class ReplayTopic:
    recorded: str  #: the topic as in the bag
    name: str  #: the topic it is published on (after --remap)
    type_name: str  #: pkg/msg/Type
    qos: ReplayQos
    stamped: bool  #: the type starts with a std_msgs/Header


@dataclass
class ReplayMessage:
    topic: str  #: published name
    data: bytes
    log_ns: int  #: recorded receive time
    time_ns: int  #: sample time (lockstep order)
    index: int  #: position in the file
    rank: int = 1  #: 0 = /clock, 1 = other, 2 = step topic (tie order at equal time)


@dataclass
class ReplaySource:
    path: Path
    topics: dict[str, ReplayTopic]  #: published name -> topic
    messages: list[ReplayMessage]  #: file order
    truncated: bool
    recorded_topics: dict[str, tuple[str, int]] = field(default_factory=dict)  #: all: type, count
    answers_per_stamp: dict[str, int] = field(default_factory=dict)  #: recorded topic -> joints
    lost: list[str] = field(default_factory=list)  #: unreadable chunks, described

    def published_name(self, recorded: str) -> str | None:
        """The name a recorded topic is published on; None if it is not replayed."""
        recorded = absolute(recorded)
        return next((t.name for t in self.topics.values() if t.recorded == recorded), None)


def load_source(
    path: str | Path,
    topics: Sequence[str] | None = None,
    exclude: Sequence[str] = (),
    remaps: dict[str, str] | None = None,
    step_topic: str = DEFAULT_STEP_TOPIC,
    default_depth: int = 100,
    include_hidden: bool = False,
) -> ReplaySource:
    """Read what a replay publishes from `path` (read-only), with clear errors for bad bags."""
    path = Path(path)
    if not path.is_file():
        raise BagError(f'{path}: no such file')
    remaps = remaps or {}
    raw, records = read_records(path)
    wanted = None if not topics else {absolute(t) for t in topics}
    dropped = {absolute(t) for t in exclude}
    kept: dict[int, ReplayTopic] = {}
    skipped: set[int] = set()
    messages: list[ReplayMessage] = []
    counts: dict[int, int] = {}
    joints_at: dict[int, dict[int, set]] = {}
    step_topic = absolute(step_topic)

    def topic_for(channel) -> ReplayTopic | None:
        if channel.id in kept:
            return kept[channel.id]
        if channel.id in skipped:
            return None
        name = absolute(channel.topic)
        if (
            (wanted is not None and name not in wanted)
            or name in dropped
            or (wanted is None and not include_hidden and name in HIDDEN_TOPICS)
        ):
            skipped.add(channel.id)
            return None
        schema = raw.schemas.get(channel.schema_id)
        if channel.message_encoding != 'cdr':
            raise BagError(
                f'{path}: {name} is encoded {channel.message_encoding!r}; only ROS 2 '
                "'cdr' messages can be replayed (exclude it with --exclude)"
            )
        if schema is None or schema.encoding != 'ros2msg' or schema.name.count('/') != 2:
            what = 'no schema' if schema is None else f'schema {schema.name!r} ({schema.encoding})'
            raise BagError(f'{path}: {name} has {what}, not a ROS 2 pkg/msg/Type (exclude it with --exclude)')
        _check_contract(path, name, schema.name)
        definition = schema.data.decode('utf-8', errors='replace')
        topic = ReplayTopic(
            recorded=name,
            name=remaps.get(name, name),
            type_name=schema.name,
            qos=replay_qos(channel.metadata.get('offered_qos_profiles', ''), default_depth),
            stamped=cdr.definition_starts_with_header(schema.name, definition),
        )
        kept[channel.id] = topic
        return topic

    for index, (channel, message) in enumerate(records):
        counts[channel.id] = counts.get(channel.id, 0) + 1
        if absolute(channel.topic) == DEFAULT_ANSWER_TOPIC:
            # distinct joints answered per stamp: how many answers a lockstep step waits for
            answer = _joint_state(message.data)
            if answer is not None and answer.name:
                joints_at.setdefault(channel.id, {}).setdefault(answer.stamp_ns, set()).add(answer.name[0])
        topic = topic_for(channel)
        if topic is None:
            continue
        data = bytes(message.data)
        if topic.type_name == CLOCK_TYPE:
            time_ns, rank = cdr.leading_time_ns(data), 0
        else:
            stamp = cdr.leading_time_ns(data) if topic.stamped else None
            if stamp == 0 and message.log_time >= _WALL_CLOCK_NS:
                stamp = None  # an unset stamp in a wall-clock recording: use receive time
            time_ns = message.log_time if stamp is None else stamp
            rank = 2 if topic.recorded == step_topic else 1
        messages.append(
            ReplayMessage(
                topic.name,
                data,
                int(message.log_time),
                int(message.log_time if time_ns is None else time_ns),
                index,
                rank,
            )
        )
    for channel in raw.channels.values():  # a replayed contract topic without messages too
        name = absolute(channel.topic)
        if channel.id not in kept and not ((wanted is not None and name not in wanted) or name in dropped):
            schema = raw.schemas.get(channel.schema_id)
            if schema is not None:
                _check_contract(path, name, schema.name)
    recorded = {}
    for cid, channel in raw.channels.items():
        schema = raw.schemas.get(channel.schema_id)
        recorded[absolute(channel.topic)] = (schema.name if schema else '?', counts.get(cid, 0))
    if wanted is not None:
        absent = sorted(wanted - set(recorded))
        if absent:
            raise BagError(
                f'{path}: no topic {", ".join(absent)} in the bag (it has {", ".join(sorted(recorded)) or "no topics"})'
            )
    if not messages:
        raise BagError(f'{path}: no messages to replay' + (' (file truncated)' if raw.truncated else ''))
    answers = {
        absolute(raw.channels[cid].topic): max((len(j) for j in per.values()), default=0)
        for cid, per in joints_at.items()
    }
    names = [t.name for t in kept.values()]
    clashes = sorted({n for n in names if names.count(n) > 1})
    if clashes:
        raise BagError(f'{path}: several recorded topics would be published on {", ".join(clashes)}')
    return ReplaySource(
        path=path,
        topics={t.name: t for t in kept.values()},
        messages=messages,
        truncated=raw.truncated,
        recorded_topics=recorded,
        answers_per_stamp=answers,
        lost=[c.describe(raw.channels) for c in raw.lost_chunks],
    )


def _check_contract(path: Path, name: str, type_name: str) -> None:
    """A contract topic (ballplate_common.interfaces) must have its contract type: a controller
    fed a foreign type on ball/state would not start or would misread it."""
    contract = contract_topic(name)
    if contract is None:
        return
    expected = CONTRACT_TYPES[contract]
    if type_name not in (expected, expected.replace('/msg/', '/')):
        raise BagError(
            f'{path}: {name} has type {type_name}, expected {expected} (the topic '
            f'contract, docs/recording.md); leave it out with --exclude {name}'
        )


def _joint_state(data: bytes) -> cdr.JointStateFields | None:
    """A recorded sensor_msgs/JointState's fields; None if it is not one (little-endian CDR)."""
    try:
        return cdr.decode_joint_state(bytes(data))
    except ValueError:
        return None


def describe(source: ReplaySource) -> str:
    lines = [f'{source.path}' + (' (truncated: replaying what it has)' if source.truncated else '')]
    lines += [f'  lost: {text}' for text in source.lost]
    for name, (type_name, count) in sorted(source.recorded_topics.items()):
        mark = ''
        for t in source.topics.values():
            if t.recorded == name:
                mark = (
                    (f'-> {t.name} ' if t.name != name else '')
                    + f'[{t.qos.reliability}/{t.qos.durability}, depth {t.qos.depth}'
                    + ('' if t.qos.recorded else ', no recorded QoS: default')
                    + ']'
                )
        lines.append(f'  {name:32s} {type_name:32s} {count:7d}  {mark or "(not replayed)"}')
    return '\n'.join(lines)
