"""Replay a recorded run: re-publish its topics with their recorded timing or in lockstep.

    python -m ballplate_record.replay BAG [--rate R | --lockstep] [--topics T ...]
                                          [--exclude T ...] [--remap FROM:=TO ...]
                                          [--answers N] [--wait-subscribers N] [--list]

*Timed* (default): every selected message is published at its recorded receive time
(``log_time``) scaled by ``1/--rate``, in recorded order. A recorded ``/clock`` is replayed like
any topic, so ``use_sim_time`` nodes follow it.

*Lockstep* (``--lockstep``): messages go out in the order of their sample times -- the header
stamp where the type starts with a ``std_msgs/Header``, the clock value for ``/clock``, else the
receive time -- with ``/clock`` first and the step topic (``plate/joint_states``) last at equal
times; that is the order the lockstep simulator publishes a step in. ``/clock`` comes from the bag
(synthesised at each step's stamp if the bag has none, e.g. a hardware run). After each step
message the replay waits until the answers to that step have arrived on ``--wait-for``
(``plate/effort_command``: as many distinct joint names stamped with the step's stamp as the
recorded run had, or ``--answers N``), re-sending the step message every ``--resend-period`` s,
so a controller under test sees exactly the recorded inputs (open-loop replay) as fast as it
answers. With ``--answers 0`` it paces only by the reliable subscribers' acknowledgements.

Open-loop replay of a controller against the recorded sensor stream::

    python -m ballplate_record.replay run.mcap --lockstep \
        --topics /clock ball/state plate/joint_states reference/x reference/y
    # plus controller_x/_y (use_sim_time:=true) and a recorder of plate/effort_command

Each topic is published with the QoS recorded in its channel's ``offered_qos_profiles`` (the
strongest reliability/durability offered, since a reliable transient-local writer serves every
reader; recorded depth, or ``--qos-depth`` where the recording says 0 = unknown).

The planning half of this module (reading, selecting, ordering, QoS) is pure; rclpy is imported
only by the node (:func:`main`). The bag is opened read-only.
"""
from __future__ import annotations

import argparse
import re
import struct
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import yaml

from ballplate_common import interfaces as itf

from .bag import CONTRACT_TYPES, BagError, contract_topic, read_records

CLOCK_TOPIC = '/clock'
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'
HIDDEN_TOPICS = ('/rosout', '/parameter_events')
DEFAULT_STEP_TOPIC = '/' + itf.TOPIC_JOINT_STATES
DEFAULT_ANSWER_TOPIC = '/' + itf.TOPIC_EFFORT_COMMAND
_INFINITE_SEC = 9223372036          # rmw's "infinite" duration as rosbag2 writes it (sec part)
# Receive times at or after this (2001) are wall clock; before it, sim time, where a zero stamp is
# the sample at t = 0 (recorded late, its receive time can be a step later).
_WALL_CLOCK_NS = 10**18
_CDR_LE = b'\x00\x01\x00\x00'       # CDR encapsulation header, little endian
_CONSTANT = re.compile(r'^\S+\s+[A-Za-z0-9_]+\s*=')   # TYPE NAME=value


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
    deadline_ns: int | None = None          #: None = the rmw default (infinite)
    lifespan_ns: int | None = None
    liveliness: str | None = None
    liveliness_lease_ns: int | None = None
    avoid_ros_namespace_conventions: bool = False
    recorded: bool = True                   #: False: the channel had no QoS metadata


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

    reliability = ('reliable' if any(o.get('reliability') == 'reliable' for o in offers)
                   else 'best_effort')
    durability = ('transient_local' if any(o.get('durability') == 'transient_local' for o in offers)
                  else 'volatile')
    depth = max(int(o.get('depth') or 0) for o in offers) or default_depth
    liveliness = agreed('liveliness')
    return ReplayQos(reliability=reliability, durability=durability, depth=depth,
                     deadline_ns=agreed('deadline', _duration_ns),
                     lifespan_ns=agreed('lifespan', _duration_ns),
                     liveliness=liveliness if liveliness in ('automatic', 'manual_by_topic') else None,
                     liveliness_lease_ns=agreed('liveliness_lease_duration', _duration_ns),
                     avoid_ros_namespace_conventions=bool(agreed('avoid_ros_namespace_conventions')))


# ----------------------------------------------------------------------------- reading
@dataclass(frozen=True)
class ReplayTopic:
    recorded: str          #: the topic as in the bag
    name: str              #: the topic it is published on (after --remap)
    type_name: str         #: pkg/msg/Type
    qos: ReplayQos
    stamped: bool          #: the type starts with a std_msgs/Header


@dataclass
class ReplayMessage:
    topic: str             #: published name
    data: bytes
    log_ns: int            #: recorded receive time
    time_ns: int           #: sample time (lockstep order)
    index: int             #: position in the file
    rank: int = 1          #: 0 = /clock, 1 = other, 2 = step topic (tie order at equal time)


@dataclass
class ReplaySource:
    path: Path
    topics: dict[str, ReplayTopic]                     #: published name -> topic
    messages: list[ReplayMessage]                      #: file order
    truncated: bool
    recorded_topics: dict[str, tuple[str, int]] = field(default_factory=dict)  #: all: type, count
    answers_per_stamp: dict[str, int] = field(default_factory=dict)  #: recorded topic -> joints
    lost: list[str] = field(default_factory=list)      #: unreadable chunks, described


def schema_starts_with_header(definition: str) -> bool:
    """True if a ros2msg definition's first field is a std_msgs/Header."""
    for line in definition.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line or _CONSTANT.match(line):
            continue
        if line.startswith('=' * 10):
            return False
        return line.split()[0] in ('std_msgs/Header', 'std_msgs/msg/Header', 'Header')
    return False


def cdr_time_ns(data: bytes) -> int | None:
    """The builtin_interfaces/Time right after the CDR encapsulation header (a Header's stamp,
    a Clock's value), in ns; None if the buffer is too short."""
    if len(data) < 12:
        return None
    order = '<' if data[1] == 1 else '>'
    sec, nsec = struct.unpack_from(order + 'iI', data, 4)
    return sec * 1_000_000_000 + nsec


def clock_cdr(time_ns: int) -> bytes:
    """A serialised rosgraph_msgs/Clock (little-endian CDR)."""
    return _CDR_LE + struct.pack('<iI', time_ns // 1_000_000_000, time_ns % 1_000_000_000)


def load_source(path: str | Path, topics: Sequence[str] | None = None,
                exclude: Sequence[str] = (), remaps: dict[str, str] | None = None,
                step_topic: str = DEFAULT_STEP_TOPIC, default_depth: int = 100,
                include_hidden: bool = False) -> ReplaySource:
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
        if ((wanted is not None and name not in wanted) or name in dropped
                or (wanted is None and not include_hidden and name in HIDDEN_TOPICS)):
            skipped.add(channel.id)
            return None
        schema = raw.schemas.get(channel.schema_id)
        if channel.message_encoding != 'cdr':
            raise BagError(f'{path}: {name} is encoded {channel.message_encoding!r}; only ROS 2 '
                           "'cdr' messages can be replayed (exclude it with --exclude)")
        if schema is None or schema.encoding != 'ros2msg' or schema.name.count('/') != 2:
            what = 'no schema' if schema is None else f'schema {schema.name!r} ({schema.encoding})'
            raise BagError(f'{path}: {name} has {what}, not a ROS 2 pkg/msg/Type '
                           '(exclude it with --exclude)')
        _check_contract(path, name, schema.name)
        definition = schema.data.decode('utf-8', errors='replace')
        topic = ReplayTopic(recorded=name, name=remaps.get(name, name), type_name=schema.name,
                            qos=replay_qos(channel.metadata.get('offered_qos_profiles', ''),
                                           default_depth),
                            stamped=schema_starts_with_header(definition))
        kept[channel.id] = topic
        return topic

    for index, (channel, message) in enumerate(records):
        counts[channel.id] = counts.get(channel.id, 0) + 1
        if absolute(channel.topic) == DEFAULT_ANSWER_TOPIC:
            # distinct joints answered per stamp: how many answers a lockstep step waits for
            stamp = cdr_time_ns(message.data)
            joint = _first_joint_name(message.data)
            if stamp is not None and joint is not None:
                joints_at.setdefault(channel.id, {}).setdefault(stamp, set()).add(joint)
        topic = topic_for(channel)
        if topic is None:
            continue
        data = bytes(message.data)
        if topic.type_name == CLOCK_TYPE:
            time_ns, rank = cdr_time_ns(data), 0
        else:
            stamp = cdr_time_ns(data) if topic.stamped else None
            if stamp == 0 and message.log_time >= _WALL_CLOCK_NS:
                stamp = None       # an unset stamp in a wall-clock recording: use receive time
            time_ns = message.log_time if stamp is None else stamp
            rank = 2 if topic.recorded == step_topic else 1
        messages.append(ReplayMessage(topic.name, data, int(message.log_time),
                                      int(message.log_time if time_ns is None else time_ns),
                                      index, rank))
    for channel in raw.channels.values():       # a replayed contract topic without messages too
        name = absolute(channel.topic)
        if channel.id not in kept and not ((wanted is not None and name not in wanted)
                                           or name in dropped):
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
            raise BagError(f'{path}: no topic {", ".join(absent)} in the bag (it has '
                           f'{", ".join(sorted(recorded)) or "no topics"})')
    if not messages:
        raise BagError(f'{path}: no messages to replay'
                       + (' (file truncated)' if raw.truncated else ''))
    answers = {absolute(raw.channels[cid].topic): max((len(j) for j in per.values()), default=0)
               for cid, per in joints_at.items()}
    names = [t.name for t in kept.values()]
    clashes = sorted({n for n in names if names.count(n) > 1})
    if clashes:
        raise BagError(f'{path}: several recorded topics would be published on {", ".join(clashes)}')
    return ReplaySource(path=path, topics={t.name: t for t in kept.values()}, messages=messages,
                        truncated=raw.truncated, recorded_topics=recorded, answers_per_stamp=answers,
                        lost=[c.describe(raw.channels) for c in raw.lost_chunks])


def _check_contract(path: Path, name: str, type_name: str) -> None:
    """A contract topic (ballplate_common.interfaces) must have its contract type: a controller
    fed a foreign type on ball/state would not start or would misread it."""
    contract = contract_topic(name)
    if contract is None:
        return
    expected = CONTRACT_TYPES[contract]
    if type_name not in (expected, expected.replace('/msg/', '/')):
        raise BagError(f'{path}: {name} has type {type_name}, expected {expected} (the topic '
                       f'contract, docs/recording.md); leave it out with --exclude {name}')


def _first_joint_name(data: bytes) -> str | None:
    """The first entry of a CDR sensor_msgs/JointState's ``name`` (after the Header)."""
    try:
        order = '<' if data[1] == 1 else '>'
        pos = 4 + 8                                            # encapsulation, stamp
        (n,) = struct.unpack_from(order + 'I', data, pos)      # frame_id length (incl. NUL)
        pos += 4 + n
        pos = 4 + ((pos - 4 + 3) & ~3)                         # align 4 (relative to the body)
        (count,) = struct.unpack_from(order + 'I', data, pos)
        if count == 0:
            return None
        pos += 4
        (n,) = struct.unpack_from(order + 'I', data, pos)
        return bytes(data[pos + 4:pos + 4 + n - 1]).decode('utf-8')
    except (struct.error, IndexError, UnicodeDecodeError):
        return None


# ----------------------------------------------------------------------------- plans
@dataclass
class Batch:
    """Messages published back to back; ``step_ns`` set: then wait for that step's answers."""
    messages: list[ReplayMessage]
    step_ns: int | None = None
    step: ReplayMessage | None = None


def timed_order(source: ReplaySource) -> list[ReplayMessage]:
    """Recorded order on the recorded receive clock."""
    return sorted(source.messages, key=lambda m: (m.log_ns, m.index))


def lockstep_plan(source: ReplaySource, step_topic: str = DEFAULT_STEP_TOPIC) -> list[Batch]:
    """Batches in sample-time order, each ending with one step message.

    Before the step stamped t_k go every other message with sample time <= t_k (``/clock``
    first) and, of every topic but ``/clock``, its messages up to the first stamped >= t_k. A
    synchronised controller waits for exactly that (a reference stamped >= t_k: the reference
    node publishes one period ahead, and its sim-time timer skips a tick now and then), and it
    uses the newest input stamped <= t_k, so a message ahead changes nothing it computes.
    Exact repeats (a lockstep simulator's re-sends of an unanswered step) and a step whose stamp
    was already stepped are dropped. Without a recorded /clock, a Clock message at each step's
    stamp goes before the step.
    """
    step_name = next((t.name for t in source.topics.values()
                      if t.recorded == absolute(step_topic)), None)
    has_clock = any(t.type_name == CLOCK_TYPE for t in source.topics.values())
    seen: set[tuple[str, bytes]] = set()
    others: list[ReplayMessage] = []
    steps: list[ReplayMessage] = []
    stepped: set[int] = set()
    for msg in sorted(source.messages, key=lambda m: (m.time_ns, m.rank, m.index)):
        key = (msg.topic, msg.data)
        if key in seen:
            continue
        seen.add(key)
        if msg.topic == step_name:
            if msg.time_ns not in stepped:
                stepped.add(msg.time_ns)
                steps.append(msg)
        else:
            others.append(msg)
    released = [False] * len(others)
    by_topic: dict[str, list[int]] = {}
    for i, msg in enumerate(others):
        if msg.rank == 1:                       # not /clock
            by_topic.setdefault(msg.topic, []).append(i)
    cursor = {topic: 0 for topic in by_topic}
    batches: list[Batch] = []
    i = 0
    clock_ns = None
    for step in steps:
        batch: list[ReplayMessage] = []
        while i < len(others) and others[i].time_ns <= step.time_ns:
            if not released[i]:
                batch.append(others[i])
                released[i] = True
            i += 1
        for topic, indices in by_topic.items():
            j = cursor[topic]
            while j < len(indices):
                idx = indices[j]
                if not released[idx]:
                    batch.append(others[idx])
                    released[idx] = True
                if others[idx].time_ns >= step.time_ns:
                    break
                j += 1
            cursor[topic] = j
        if not has_clock and (clock_ns is None or step.time_ns > clock_ns):
            batch.append(ReplayMessage(CLOCK_TOPIC, clock_cdr(step.time_ns), step.log_ns,
                                       step.time_ns, -1, 0))
            clock_ns = step.time_ns
        batch.append(step)
        batches.append(Batch(batch, step.time_ns, step))
    rest = [m for k, m in enumerate(others) if not released[k]]
    if rest:
        batches.append(Batch(rest))
    return batches


def describe(source: ReplaySource) -> str:
    lines = [f'{source.path}' + (' (truncated: replaying what it has)' if source.truncated else '')]
    lines += [f'  lost: {text}' for text in source.lost]
    for name, (type_name, count) in sorted(source.recorded_topics.items()):
        mark = ''
        for t in source.topics.values():
            if t.recorded == name:
                mark = (f'-> {t.name} ' if t.name != name else '') + \
                    f'[{t.qos.reliability}/{t.qos.durability}, depth {t.qos.depth}' + \
                    ('' if t.qos.recorded else ', no recorded QoS: default') + ']'
        lines.append(f'  {name:32s} {type_name:32s} {count:7d}  {mark or "(not replayed)"}')
    return '\n'.join(lines)


# ----------------------------------------------------------------------------- the node
def _qos_profile(q: ReplayQos):
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

    kwargs = dict(history=HistoryPolicy.KEEP_LAST, depth=q.depth,
                  reliability=(ReliabilityPolicy.RELIABLE if q.reliability == 'reliable'
                               else ReliabilityPolicy.BEST_EFFORT),
                  durability=(DurabilityPolicy.TRANSIENT_LOCAL if q.durability == 'transient_local'
                              else DurabilityPolicy.VOLATILE),
                  avoid_ros_namespace_conventions=q.avoid_ros_namespace_conventions)
    if q.deadline_ns:
        kwargs['deadline'] = Duration(nanoseconds=q.deadline_ns)
    if q.lifespan_ns:
        kwargs['lifespan'] = Duration(nanoseconds=q.lifespan_ns)
    if q.liveliness == 'manual_by_topic':
        kwargs['liveliness'] = LivelinessPolicy.MANUAL_BY_TOPIC
    if q.liveliness_lease_ns:
        kwargs['liveliness_lease_duration'] = Duration(nanoseconds=q.liveliness_lease_ns)
    return QoSProfile(**kwargs)


def make_node(source: ReplaySource, opts):
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from ballplate_common.rosutil import stamp_to_ns, steady_clock

    from .recorder_node import message_class

    class ReplayNode(Node):
        def __init__(self):
            super().__init__('replay')
            self.done = False
            self.exit_code = 0
            self.pubs = {}
            topics = dict(source.topics)
            if opts.lockstep and not any(t.type_name == CLOCK_TYPE for t in topics.values()):
                topics[CLOCK_TOPIC] = ReplayTopic(CLOCK_TOPIC, CLOCK_TOPIC, CLOCK_TYPE,
                                                  ReplayQos(depth=10), False)
            for name, topic in topics.items():
                try:
                    cls = message_class(topic.type_name)
                except (ImportError, AttributeError, ValueError) as exc:
                    raise BagError(f'{name}: message type {topic.type_name} is not installed '
                                   f'({exc}); exclude the topic with --exclude') from None
                self.pubs[name] = self.create_publisher(cls, name, _qos_profile(topic.qos))
            self.step_name = None
            for t in source.topics.values():
                if t.recorded == absolute(opts.step_topic):
                    self.step_name = t.name
            self.started = False
            self.ready_since = None          # wall time since every reader is matched
            self.wall_start = time.monotonic()
            self.published = 0
            steady = steady_clock()
            if opts.lockstep:
                self.batches = lockstep_plan(source, opts.step_topic)
                self.next_batch = 0
                self.waiting = None          # (step_ns, step message, sent wall, first wall)
                self.answers: dict[int, set] = {}
                self.expected = opts.answers
                self.answer_topic = absolute(opts.wait_for)
                if self.answer_topic in self.pubs and self.expected:
                    raise BagError(f'{self.answer_topic} is both replayed and awaited as the answer '
                                   f'topic: drop it (--exclude {self.answer_topic}) or remap it '
                                   f'(--remap {self.answer_topic}:=/recorded{self.answer_topic})')
                if self.expected:
                    self.create_subscription(JointState, self.answer_topic, self._on_answer, 100)
                self.create_timer(0.005, self._watchdog, clock=steady)
                self.stamp_to_ns = stamp_to_ns
            else:
                self.order = timed_order(source)
                self.next_msg = 0
                self.create_timer(0.001, self._tick, clock=steady)
            self.get_logger().info(
                f'replaying {source.path} ({"lockstep" if opts.lockstep else f"rate {opts.rate}"}): '
                f'{len(source.messages)} messages on {len(source.topics)} topics')

        # ---------------------------------------------------------------- start-up
        def _ready(self) -> bool:
            """Every reader in the graph is matched (messages sent before a best-effort reader
            matched are lost for it), and the step topic has its readers."""
            for name, pub in self.pubs.items():
                if pub.get_subscription_count() < self.count_subscribers(name):
                    return False
            if self.step_name is not None and \
                    self.pubs[self.step_name].get_subscription_count() < opts.wait_subscribers:
                return False
            if opts.lockstep and self.expected and \
                    self.count_publishers(self.answer_topic) < opts.wait_publishers:
                return False
            return True

        def _start_if_ready(self) -> bool:
            if self.started:
                return True
            now = time.monotonic()
            if self._ready():
                if self.ready_since is None:
                    self.ready_since = now
                if now - self.ready_since >= opts.settle:
                    self.started = True
                    self.t_start = now
                    self.get_logger().info('subscribers matched: starting')
                    return True
            else:
                self.ready_since = None
            if now - self.wall_start > opts.startup_timeout:
                self._fail(f'not ready after {opts.startup_timeout:.0f} s: {self._graph_text()}')
            return False

        def _graph_text(self) -> str:
            parts = [f'{name}: {pub.get_subscription_count()} of {self.count_subscribers(name)} '
                     'readers matched (QoS incompatible?)' for name, pub in self.pubs.items()
                     if pub.get_subscription_count() < self.count_subscribers(name)]
            if self.step_name is not None:
                parts.append(f'{self.pubs[self.step_name].get_subscription_count()} of '
                             f'{opts.wait_subscribers} readers on {self.step_name}')
            if opts.lockstep and self.expected:
                parts.append(f'{self.count_publishers(self.answer_topic)} of {opts.wait_publishers} '
                             f'writers on {self.answer_topic}')
            return ', '.join(parts)

        def _fail(self, text: str) -> None:
            self.get_logger().error(text)
            self.exit_code = 2
            self.done = True

        def _finish(self) -> None:
            for pub in self.pubs.values():
                pub.wait_for_all_acked(timeout=_duration(1.0))
            self.get_logger().info(f'replay finished: {self.published} messages in '
                                   f'{time.monotonic() - self.t_start:.2f} s')
            self.done = True

        def _publish(self, msg: ReplayMessage) -> None:
            self.pubs[msg.topic].publish(msg.data)
            self.published += 1

        # ---------------------------------------------------------------- timed
        def _tick(self) -> None:
            if self.done or not self._start_if_ready():
                return
            t0 = self.order[0].log_ns
            elapsed_ns = (time.monotonic() - self.t_start) * opts.rate * 1e9
            while self.next_msg < len(self.order) and \
                    self.order[self.next_msg].log_ns - t0 <= elapsed_ns:
                self._publish(self.order[self.next_msg])
                self.next_msg += 1
            if self.next_msg >= len(self.order):
                self._finish()

        # ---------------------------------------------------------------- lockstep
        def _on_answer(self, msg) -> None:
            stamp = self.stamp_to_ns(msg.header.stamp)
            if self.waiting is None or stamp != self.waiting[0]:
                return
            self.answers.setdefault(stamp, set()).update(msg.name)
            if len(self.answers[stamp]) >= self.expected:
                self.answers.pop(stamp, None)
                self.waiting = None
                self._advance()

        def _advance(self) -> None:
            """Publish batches until one ends with a step that needs answers."""
            while self.next_batch < len(self.batches):
                batch = self.batches[self.next_batch]
                self.next_batch += 1
                for msg in batch.messages:
                    self._publish(msg)
                if batch.step_ns is not None:
                    if self.expected:
                        now = time.monotonic()
                        self.waiting = (batch.step_ns, batch.step, now, now)
                        return
                    for pub in self.pubs.values():     # pace by the reliable readers' acks
                        pub.wait_for_all_acked(timeout=_duration(opts.answer_timeout))
            self._finish()

        def _watchdog(self) -> None:
            if self.done:
                return
            if not self.started:
                if self._start_if_ready():
                    self._advance()
                return
            if self.waiting is None:
                return
            stamp_ns, step, sent, first = self.waiting
            now = time.monotonic()
            if now - first > opts.answer_timeout:
                got = sorted(self.answers.get(stamp_ns, ()))
                self._fail(f'step t={stamp_ns * 1e-9:.3f} s: {len(got)} of {self.expected} answers '
                           f'on {self.answer_topic} after {opts.answer_timeout} s '
                           f'(got {got or "none"}; is the controller running with use_sim_time?)')
            elif now - sent > opts.resend_period:
                self._publish(step)
                self.waiting = (stamp_ns, step, now, first)

    return ReplayNode()


def _duration(seconds: float):
    from rclpy.duration import Duration
    return Duration(nanoseconds=int(seconds * 1e9))


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog='python -m ballplate_record.replay',
        description='Re-publish a recorded ballplate run (MCAP) with its recorded timing, or in '
                    'lockstep with /clock for open-loop controller replay.',
        epilog='ROS arguments go after --ros-args (e.g. --ros-args -r __ns:=/replayed).')
    ap.add_argument('bag', type=Path)
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument('--rate', type=float, default=1.0, help='timed replay speed factor (default 1)')
    mode.add_argument('--lockstep', action='store_true',
                      help='publish /clock and the messages in sample order, each step once answered')
    ap.add_argument('--topics', nargs='+', metavar='TOPIC', help='replay only these (default: all '
                    'but /rosout, /parameter_events)')
    ap.add_argument('--exclude', nargs='+', default=[], metavar='TOPIC', help='do not replay these')
    ap.add_argument('--remap', nargs='+', default=[], metavar='FROM:=TO',
                    help='publish a recorded topic under another name')
    ap.add_argument('--step-topic', default=DEFAULT_STEP_TOPIC,
                    help=f'lockstep: the topic whose messages are steps (default {DEFAULT_STEP_TOPIC})')
    ap.add_argument('--wait-for', default=DEFAULT_ANSWER_TOPIC, metavar='TOPIC',
                    help=f'lockstep: JointState answers to a step (default {DEFAULT_ANSWER_TOPIC})')
    ap.add_argument('--answers', type=int, default=None, metavar='N',
                    help='lockstep: distinct joint names to await per step (default: as recorded; '
                         '0: pace by acknowledgements only)')
    ap.add_argument('--wait-subscribers', type=int, default=None, metavar='N',
                    help='start once the step topic has N readers (default: 1 lockstep, 0 timed)')
    ap.add_argument('--wait-publishers', type=int, default=None, metavar='N',
                    help='lockstep: start once the answer topic has N writers (default: --answers)')
    ap.add_argument('--answer-timeout', type=float, default=10.0, metavar='S',
                    help='lockstep: give up (exit 2) when a step is unanswered this long (wall s)')
    ap.add_argument('--resend-period', type=float, default=0.2, metavar='S',
                    help='lockstep: re-send an unanswered step message this often (wall s)')
    ap.add_argument('--startup-timeout', type=float, default=60.0, metavar='S')
    ap.add_argument('--settle', type=float, default=0.2, metavar='S',
                    help='wall seconds every reader must stay matched before the first message')
    ap.add_argument('--qos-depth', type=int, default=100, help='history depth where the recording '
                    'has none (rmw reports 0)')
    ap.add_argument('--include-hidden', action='store_true', help='also /rosout, /parameter_events')
    ap.add_argument('--list', action='store_true', help='print the topics and the QoS, then exit')
    return ap


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if '--ros-args' in argv:                  # everything after it is rcl's (see --help)
        at = argv.index('--ros-args')
        argv, ros_args = argv[:at], argv[at:]
    opts = build_parser().parse_args(argv)
    if not opts.rate > 0.0:
        print('error: --rate must be > 0', file=sys.stderr)
        return 1
    try:
        source = load_source(opts.bag, opts.topics, opts.exclude, parse_remaps(opts.remap),
                             opts.step_topic, opts.qos_depth, opts.include_hidden)
        if opts.answers is None:
            opts.answers = source.answers_per_stamp.get(absolute(opts.wait_for), 0) if opts.lockstep else 0
        if opts.answers < 0:
            raise ValueError('--answers must be >= 0')
        if opts.wait_subscribers is None:
            opts.wait_subscribers = 1 if opts.lockstep else 0
        if opts.wait_publishers is None:
            opts.wait_publishers = opts.answers
        if opts.lockstep and not any(t.recorded == absolute(opts.step_topic)
                                     for t in source.topics.values()):
            raise ValueError(f'--lockstep needs the step topic {absolute(opts.step_topic)} among the '
                             'replayed topics')
    except (BagError, ValueError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    if source.truncated:
        print(f'note: {source.path} is truncated (no footer): replaying its complete records',
              file=sys.stderr)
    for text in source.lost:
        print(f'note: {source.path}: {text}; replaying the other chunks', file=sys.stderr)
    if opts.list:
        print(describe(source))
        return 0

    from ballplate_common.rosutil import run_node

    def factory():
        try:
            return make_node(source, opts)
        except BagError as exc:
            print(f'error: {exc}', file=sys.stderr)
            raise SystemExit(1)

    return run_node(factory, ['replay'] + ros_args, executor_kind='single')


if __name__ == '__main__':
    sys.exit(main())
