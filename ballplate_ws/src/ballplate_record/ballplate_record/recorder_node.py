"""Recorder node: every topic of a run, raw, into one MCAP file (rosbag2-compatible).

Parameters:
  output (string, required)      the .mcap file to write (parent directory must exist)
  topics (string[], default [])  topics to record; empty = discover all (see below)
  include_hidden (bool, false)   with discovery, also record /rosout and /parameter_events
  discovery_period_s (0.1)       how often the graph is polled for new topics/publishers
  chunk_interval_s (0.5)         a chunk is closed and flushed at least this often
                                 (bounds what SIGKILL loses; see docs/recording.md)
  chunk_size (1048576)           ... or when it reaches this many bytes
  compression ('zstd')           zstd | lz4 | none
  compression_level (0)          0 = auto: zstd level 3 (zstd's default), level 1 once a
                                 sensor_msgs/Image topic is recorded (docs/recording.md, "Images");
                                 else the zstd (-7..22) or lz4 (0..16) level
  qos_history ('keep_all')       keep_all: the recorder's reader never drops what it received
                                 (see "What is never lost" below); keep_last: qos_depth deep
  qos_depth (1000)               subscription history depth with qos_history keep_last
  run_metadata (string[], [])    'key=value' items written as the MCAP metadata record
                                 'ballplate' (scenario, controller, profile, seed, ...)
  start_gate.after (string[])    topics whose every writer must be matched before ...
  start_gate.topic (string, '')  ... this topic is subscribed (its readers start a lockstep run)
  start_gate.timeout_s (20.0)    open the gate anyway after this long, with a warning
  graph.expected_nodes (string[], [])  the run's node names; [] = no census. A node of another
                                 name in the graph, or an expected name held twice, is logged as
                                 an error once and listed in the 'ballplate_graph' record

The start gate exists because DDS discovery is pairwise: the simulator may see every node while
the recorder has not yet discovered one of them (one pair took 3 s, the participant announcement
period, in a CI run) and would then miss that node's messages from t = 0. The simulator starts
once the recorder reads ``plate/joint_states``; with ``start_gate.topic:=/plate/joint_states`` the
recorder reads it only when every ``start_gate.after`` topic has a writer and all of that topic's
writers in its view are matched. 'start gate open' is logged then (also without a gate topic,
for scripts that wait for the recorder).

Timestamps: log_time = receive time on the node clock (sim time under use_sim_time);
publish_time = the message's header stamp if its first field is a std_msgs/Header with a
non-zero stamp, else the receive time; sequence = the receive count on the channel (1, 2, ...).
The node spins rclpy's EventsExecutor, which cuts its CPU per message to about half of the
SingleThreadedExecutor's (bench/bench_record.py) but passes no message info, so the publisher's
sequence number is not available.

A topic is subscribed once it has a publisher, with the QoS rosbag2 would request: reliable only
if every publisher offers reliable, transient-local only if every publisher does (a reliable
subscription does not hear a best-effort publisher).

What is never lost: the reader keeps all (KEEP_ALL) it has received until the executor takes it,
so nothing the recorder received is dropped on its side (a KEEP_LAST 1000 reader silently lost
4 800 of 12 000 messages after a 1 s hold at 3 kHz); when it falls behind, DDS flow control
holds the rest in the publisher's history. What a publisher could no longer re-send (its
KEEP_LAST history overwritten: interfaces.QUEUE_DEPTH samples, 2 s at 100 Hz, 1 s of camera
frames) DDS reports as lost: counted per topic, logged as an error, and written with the received
counts in the 'ballplate_record' metadata record (at the first loss of a topic and at the end).
"""

from __future__ import annotations

import importlib
import json
import signal
import sys
import time

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ballplate_common.cdr import definition_starts_with_header, header_stamp_ns
from ballplate_common.rosutil import declare, run_node, steady_clock

from . import census as census_mod
from .mcap_rosbag import (
    LZ4_LEVELS,
    BagWriter,
    DefinitionNotFound,
    full_message_definition,
    qos_profile_dict,
    qos_profiles_yaml,
)

HIDDEN_TOPICS = ('/rosout', '/parameter_events')
IMAGE_TYPES = ('sensor_msgs/msg/Image',)
#: zstd level with image topics (compression_level 0): docs/recording.md, "Images" (level 3 cost
#: 4x the CPU per frame for 17 % less file)
ZSTD_LEVEL_IMAGES = 1
#: name of the metadata record with the recorder's own counts
SUMMARY_METADATA = 'ballplate_record'


def message_class(type_name: str):
    """'pkg/msg/Type' -> the generated Python class."""
    pkg, ns, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.{ns}'), name)


def _policy_str(policy) -> str:
    try:
        return policy.short_key
    except AttributeError:
        return 'unknown'


def endpoint_qos_dict(qos: QoSProfile) -> dict:
    return qos_profile_dict(
        history=_policy_str(qos.history),
        depth=qos.depth,
        reliability=_policy_str(qos.reliability),
        durability=_policy_str(qos.durability),
        deadline_ns=qos.deadline.nanoseconds,
        lifespan_ns=qos.lifespan.nanoseconds,
        liveliness=_policy_str(qos.liveliness),
        liveliness_lease_duration_ns=qos.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions,
    )


def parse_run_metadata(items) -> dict[str, str]:
    out = {}
    for item in items:
        key, sep, value = item.partition('=')
        if not sep or not key.strip():
            raise ValueError(f"run_metadata item {item!r} is not 'key=value'")
        out[key.strip()] = value.strip()
    return out


class Recorder(Node):
    def __init__(self) -> None:
        super().__init__('recorder')
        output = declare(self, 'output', '', 'The .mcap file to write (required).', read_only=True)
        if not output:
            raise ValueError("parameter 'output' (the .mcap file) is required")
        self._topics = list(
            declare(
                self,
                'topics',
                [''],
                'Topics to record (absolute or relative names); [""] records every topic discovered.',
                read_only=True,
            )
        )
        self._topics = [t for t in self._topics if t]
        self._include_hidden = bool(
            declare(
                self,
                'include_hidden',
                False,
                'Also record /rosout, /parameter_events and hidden topics.',
                read_only=True,
            )
        )
        period = declare(
            self,
            'discovery_period_s',
            0.1,
            'Wall seconds between topic discovery passes.',
            (0.01, 10.0),
            read_only=True,
        )
        interval = declare(
            self,
            'chunk_interval_s',
            0.5,
            'Close a chunk at least this often (wall s): what a SIGKILL can lose.',
            (0.01, 10.0),
            read_only=True,
        )
        chunk_size = declare(
            self, 'chunk_size', 1024 * 1024, 'Close a chunk at this many bytes.', (1024, 1 << 30), read_only=True
        )
        compression = declare(
            self, 'compression', 'zstd', 'Chunk compression.', choices=('zstd', 'lz4', 'none'), read_only=True
        )
        level = declare(
            self,
            'compression_level',
            0,
            'Compression level; 0 = auto (zstd: 3, or '
            f'{ZSTD_LEVEL_IMAGES} once an image topic is recorded; lz4: its default).',
            (-7, 22),
            read_only=True,
        )
        if level and compression == 'none':
            raise ValueError("compression_level needs compression zstd or lz4 (compression is 'none')")
        if level and compression == 'lz4' and not LZ4_LEVELS[0] <= level <= LZ4_LEVELS[1]:
            raise ValueError(f'compression_level {level} is not an lz4 level ({LZ4_LEVELS[0]}..{LZ4_LEVELS[1]})')
        self._auto_level = level == 0 and compression == 'zstd'
        self._history = declare(
            self,
            'qos_history',
            'keep_all',
            'Subscription history: keep_all (nothing received is dropped) or keep_last (qos_depth).',
            choices=('keep_all', 'keep_last'),
            read_only=True,
        )
        self._depth = declare(
            self,
            'qos_depth',
            1000,
            'Subscription history depth with qos_history keep_last.',
            (1, 100000),
            read_only=True,
        )
        expected_nodes = [
            n
            for n in declare(
                self,
                'graph.expected_nodes',
                [''],
                'The run\'s node names ("" = no census); any other '
                'node in the graph, or an expected name held twice, is an error logged once and listed '
                'in the ballplate_graph metadata record.',
                read_only=True,
            )
            if n
        ]
        run_metadata = parse_run_metadata(
            [
                m
                for m in declare(
                    self,
                    'run_metadata',
                    [''],
                    "'key=value' items written as the 'ballplate' metadata record.",
                    read_only=True,
                )
                if m
            ]
        )
        self.bag = BagWriter(
            output,
            compression=compression,
            chunk_size=chunk_size,
            chunk_interval_s=interval,
            compression_level=level or None,
        )
        if run_metadata:
            self.bag.add_metadata('ballplate', run_metadata)
        self._received: dict[str, list[int]] = {}  # topic -> [messages received]
        self._lost: dict[str, int] = {}  # topic -> messages DDS reported lost
        self._lost_before_start: dict[str, int] = {}  # ... before the topic's first message
        self._census = (
            census_mod.GraphCensus.of(expected_nodes, self.get_fully_qualified_name()) if expected_nodes else None
        )
        self._gate_topic = self._absolute(
            declare(
                self,
                'start_gate.topic',
                '',
                'Topic subscribed only once every start_gate.after topic has all its writers matched ("" = no gate).',
                read_only=True,
            )
        )
        self._gate_after = [
            self._absolute(t)
            for t in declare(
                self,
                'start_gate.after',
                [''],
                'Topics whose writers must all be matched before start_gate.topic is subscribed.',
                read_only=True,
            )
            if t
        ]
        self._gate_timeout = declare(
            self,
            'start_gate.timeout_s',
            20.0,
            'Wall seconds after which the start gate opens anyway (with a warning).',
            (0.0, 3600.0),
            read_only=True,
        )
        unrecorded = [t for t in self._gate_after if not self._wanted(t)]
        if unrecorded:
            raise ValueError(f'start_gate.after topics {unrecorded} are not recorded (topics)')
        self._gate_open = not self._gate_after
        self._cpu_at_gate = time.process_time()
        self._t_start = time.monotonic()
        self._subs: dict[str, tuple] = {}  # topic -> (subscription, reliability, durability)
        self._callbacks: dict[str, tuple] = {}
        self._skipped: set[str] = set()
        self._publisher_counts: dict[str, int] = {}  # topic -> publishers when last queried
        self._discover()
        # Wall-clock timers: under use_sim_time a ROS-time timer would not fire before /clock
        # starts, and the lockstep simulator does not start before the recorder subscribes.
        steady = steady_clock()
        self.create_timer(period, self._discover, clock=steady)
        # closes an aging chunk when no message arrives to do it
        self.create_timer(min(interval / 2.0, 0.1), self.bag.maybe_flush, clock=steady)
        self.get_logger().info(
            f'recording to {output}' + (f' topics {self._topics}' if self._topics else ' (all topics)')
        )

    @staticmethod
    def _absolute(topic: str) -> str:
        return '/' + topic.strip().lstrip('/') if topic.strip() else ''

    def _gate_missing(self) -> list[str]:
        """The start_gate.after topics not yet heard from every writer the graph shows."""
        missing = []
        for topic in self._gate_after:
            writers = self.count_publishers(topic)
            matched = self._subs[topic][0].get_publisher_count() if topic in self._subs else 0
            if writers == 0 or matched < writers:
                missing.append(f'{topic} ({matched} of {writers} writers matched)')
        return missing

    def _check_gate(self) -> None:
        if self._gate_open:
            return
        missing = self._gate_missing()
        waited = time.monotonic() - self._t_start
        if missing and waited < self._gate_timeout:
            return
        self._gate_open = True
        if missing:
            self.get_logger().warning(f'start gate open after {waited:.1f} s without: {", ".join(missing)}')
        else:
            self.get_logger().info(
                f'start gate open after {waited:.1f} s: every writer of {", ".join(self._gate_after)} matched'
            )
        self._cpu_at_gate = time.process_time()

    def _wanted(self, topic: str) -> bool:
        if self._topics:
            return topic in self._topics or topic.lstrip('/') in self._topics
        return self._include_hidden or topic not in HIDDEN_TOPICS

    def _take_census(self, census: census_mod.GraphCensus) -> None:
        new = census.observe(self.get_node_names_and_namespaces())
        for node, reason in new:
            self.get_logger().error(
                f'foreign node in the recorded graph: {node} ({reason}); '
                f'expected only {", ".join(sorted(census.expected))}'
            )
        if new:  # on record at once: a recorder killed later still leaves the evidence
            self.bag.add_metadata(census_mod.METADATA_NAME, census.metadata())

    def _discover(self) -> None:
        self._check_gate()
        if self._census is not None:
            self._take_census(self._census)
        for topic, types in self.get_topic_names_and_types():
            if topic in self._skipped or not self._wanted(topic):
                continue
            if topic == self._gate_topic and not self._gate_open:
                continue
            # the publishers' QoS (a costly query: ~0.5 ms a topic in rclpy, every pass) is read
            # only when their number changed; a publisher replaced between two passes by one
            # with weaker QoS keeps the count and is seen at the next change
            count = self.count_publishers(topic)
            if count == self._publisher_counts.get(topic):
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            self._publisher_counts[topic] = len(publishers)
            if not publishers:
                continue  # wait for an offer to adapt the QoS to
            if topic not in self._subs:
                self._subscribe(topic, types[0], publishers)
            else:
                self._maybe_downgrade(topic, publishers)

    @staticmethod
    def _request_for(offers) -> tuple[ReliabilityPolicy, DurabilityPolicy]:
        """rosbag2's adapt_request_to_offers: the strictest QoS every publisher satisfies."""
        reliability = (
            ReliabilityPolicy.RELIABLE
            if all(o.reliability == ReliabilityPolicy.RELIABLE for o in offers)
            else ReliabilityPolicy.BEST_EFFORT
        )
        durability = (
            DurabilityPolicy.TRANSIENT_LOCAL
            if all(o.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
            else DurabilityPolicy.VOLATILE
        )
        return reliability, durability

    def _subscribe(self, topic: str, type_name: str, publishers) -> None:
        try:
            msg_type = message_class(type_name)
            definition = full_message_definition(type_name)
            stamped = definition_starts_with_header(type_name, definition)
        except (ImportError, AttributeError, ValueError, DefinitionNotFound) as exc:
            self.get_logger().warning(f'not recording {topic} ({type_name}): {exc}')
            self._skipped.add(topic)
            return
        offers = [p.qos_profile for p in publishers]
        type_hash = str(publishers[0].topic_type_hash)
        channel = self.bag.add_topic(
            topic,
            type_name,
            definition,
            offered_qos_profiles=qos_profiles_yaml(endpoint_qos_dict(o) for o in offers),
            topic_type_hash='' if type_hash == 'INVALID' else type_hash,
        )
        clock, bag = self.get_clock(), self.bag
        if self._auto_level and type_name in IMAGE_TYPES and self.bag.compression_level != ZSTD_LEVEL_IMAGES:
            self.bag.set_compression_level(ZSTD_LEVEL_IMAGES)
            self.get_logger().info(f'{topic} is an image topic: zstd level {ZSTD_LEVEL_IMAGES}')

        received = self._received.setdefault(topic, [0])

        def on_message(data: bytes) -> None:
            now = clock.now().nanoseconds
            stamp = header_stamp_ns(data) if stamped else None
            received[0] += 1
            bag.write(channel, data, now, now if stamp is None else stamp, received[0])

        self._callbacks[topic] = (msg_type, on_message)
        self._create(topic, *self._request_for(offers))

    def _create(self, topic: str, reliability, durability) -> None:
        msg_type, on_message = self._callbacks[topic]
        history = HistoryPolicy.KEEP_ALL if self._history == 'keep_all' else HistoryPolicy.KEEP_LAST
        qos = QoSProfile(history=history, depth=self._depth, reliability=reliability, durability=durability)
        received = self._received.setdefault(topic, [0])
        counted = [0]  # this subscription's total_count so far

        def on_lost(info) -> None:
            delta, counted[0] = info.total_count - counted[0], info.total_count
            if received[0] == 0:
                # reported before the topic's first message arrived: what a transient-local
                # writer published before the recorder joined and no longer holds (2 references
                # in a real-time run), not a loss from the recording
                self._lost_before_start[topic] = self._lost_before_start.get(topic, 0) + delta
                return
            previous = self._lost.get(topic, 0)
            self._lost[topic] = previous + delta
            if previous == 0 or self._lost[topic] // 100 > previous // 100:  # the first, then every 100
                self.get_logger().error(
                    f'{topic}: {self._lost[topic]} messages lost in transport '
                    '(the publisher could no longer re-send them)'
                )
            if previous == 0:
                self.bag.add_metadata(SUMMARY_METADATA, self.summary(finished=False))

        events = SubscriptionEventCallbacks(message_lost=on_lost)
        self._subs[topic] = (
            self.create_subscription(msg_type, topic, on_message, qos, raw=True, event_callbacks=events),
            reliability,
            durability,
        )
        self.get_logger().info(f'recording {topic} {reliability.short_key}/{durability.short_key}')

    def summary(self, finished: bool) -> dict[str, str]:
        """The 'ballplate_record' record: what the recorder received and what DDS reported lost
        per topic (JSON objects), and how the file was written."""
        return {
            'received': json.dumps({t: n[0] for t, n in sorted(self._received.items())}),
            'lost': json.dumps(dict(sorted(self._lost.items()))),
            'lost_before_start': json.dumps(dict(sorted(self._lost_before_start.items()))),
            'finished': 'true' if finished else 'false',
            'compression': self.bag.compression,
            'compression_level': str(self.bag.compression_level or 'default'),
            'qos_history': self._history,
        }

    def _maybe_downgrade(self, topic: str, publishers) -> None:
        """A publisher that joins later with a weaker QoS would not be heard: resubscribe."""
        sub, reliability, durability = self._subs[topic]
        want_rel, want_dur = self._request_for([p.qos_profile for p in publishers])
        weaker_rel = reliability == ReliabilityPolicy.RELIABLE and want_rel == ReliabilityPolicy.BEST_EFFORT
        weaker_dur = durability == DurabilityPolicy.TRANSIENT_LOCAL and want_dur == DurabilityPolicy.VOLATILE
        if weaker_rel or weaker_dur:
            self.get_logger().warning(
                f'{topic}: a publisher offers weaker QoS; resubscribing as {want_rel.short_key}/{want_dur.short_key}'
            )
            self.destroy_subscription(sub)
            self._create(topic, want_rel if weaker_rel else reliability, want_dur if weaker_dur else durability)

    def close(self) -> None:
        if self.bag.finished:
            return
        if self._census is not None:
            self.bag.add_metadata(census_mod.METADATA_NAME, self._census.metadata())
        self.bag.add_metadata(SUMMARY_METADATA, self.summary(finished=True))
        lost = {t: n for t, n in self._lost.items() if n}
        if lost:
            self.get_logger().error(
                'messages lost in transport: ' + ', '.join(f'{t} {n}' for t, n in sorted(lost.items()))
            )
        self.bag.finish()
        cpu = time.process_time()
        self.get_logger().info(
            f'{self.bag.path}: {self.bag.message_count} messages; process CPU '
            f'{cpu:.2f} s, {cpu - self._cpu_at_gate:.2f} s since the start gate '
            f'opened, {self.bag.compress_cpu_s:.2f} s of it compressing'
        )


def _finish(node: Recorder) -> None:
    # further signals must not interrupt writing the summary
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    node.close()


def run(args=None, companions=()) -> int:
    """The recorder's process, with `companions` (run_node's: nodes sharing its process)."""
    # run_node turns SIGINT and SIGTERM into the end of the spin; the file is finished in
    # on_exit, whatever ended it. A SIGTERM that arrives before rclpy.init() kills the process
    # before the file exists, so nothing is lost there.
    return run_node(Recorder, args, on_exit=_finish, companions=companions)


def main(args=None) -> int:
    return run(args)


if __name__ == '__main__':
    sys.exit(main())
