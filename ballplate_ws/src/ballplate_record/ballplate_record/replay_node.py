"""The replay node: publishers with the recorded QoS, the graph queries of the start gate, and
the timers that run ``replay_plan``'s schedulers (every decision is theirs; this is the glue).

Started by ``python -m ballplate_record.replay`` (:mod:`ballplate_record.replay`), which reads the
bag and checks the options first.
"""

from __future__ import annotations

import time
from typing import Any

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from ballplate_common.rosutil import stamp_to_ns, steady_clock

from .bag import BagError
from .recorder_node import message_class
from .replay_plan import (
    LockstepSchedule,
    ReplayMessage,
    StartGate,
    TimedSchedule,
    lockstep_plan,
    published_topics,
    timed_order,
)
from .replay_source import ReplayQos, ReplaySource, absolute

#: wall periods of the timers: the timed replay's release check, the lockstep watchdog
TIMED_TICK_S = 0.001
WATCHDOG_S = 0.005


def qos_profile(q: ReplayQos) -> QoSProfile:
    kwargs: dict[str, Any] = dict(  # QoSProfile's keyword arguments
        history=HistoryPolicy.KEEP_LAST,
        depth=q.depth,
        reliability=(ReliabilityPolicy.RELIABLE if q.reliability == 'reliable' else ReliabilityPolicy.BEST_EFFORT),
        durability=(
            DurabilityPolicy.TRANSIENT_LOCAL if q.durability == 'transient_local' else DurabilityPolicy.VOLATILE
        ),
        avoid_ros_namespace_conventions=q.avoid_ros_namespace_conventions,
    )
    if q.deadline_ns:
        kwargs['deadline'] = Duration(nanoseconds=q.deadline_ns)
    if q.lifespan_ns:
        kwargs['lifespan'] = Duration(nanoseconds=q.lifespan_ns)
    if q.liveliness == 'manual_by_topic':
        kwargs['liveliness'] = LivelinessPolicy.MANUAL_BY_TOPIC
    if q.liveliness_lease_ns:
        kwargs['liveliness_lease_duration'] = Duration(nanoseconds=q.liveliness_lease_ns)
    return QoSProfile(**kwargs)


def _duration(seconds: float) -> Duration:
    return Duration(nanoseconds=int(seconds * 1e9))


class ReplayNode(Node):
    """Publishes `source` as the options of :func:`ballplate_record.replay.build_parser` say
    (``opts.answers``, ``wait_subscribers``, ``wait_publishers`` already resolved by ``main``)."""

    def __init__(self, source: ReplaySource, opts) -> None:
        super().__init__('replay')
        self.source, self.opts = source, opts
        self.done = False
        self.exit_code = 0
        self.published = 0
        self.pubs = {}
        for name, topic in published_topics(source, opts.lockstep).items():
            try:
                cls = message_class(topic.type_name)
            except (ImportError, AttributeError, ValueError) as exc:
                raise BagError(
                    f'{name}: message type {topic.type_name} is not installed ({exc}); exclude the topic with --exclude'
                ) from None
            self.pubs[name] = self.create_publisher(cls, name, qos_profile(topic.qos))
        self.step_name = source.published_name(opts.step_topic)
        self.gate = StartGate(opts.settle, opts.startup_timeout, time.monotonic())
        steady = steady_clock()
        if opts.lockstep:
            self.lockstep = LockstepSchedule(
                lockstep_plan(source, opts.step_topic), opts.answers, opts.answer_timeout, opts.resend_period
            )
            self.answer_topic = absolute(opts.wait_for)
            if opts.answers:
                self.create_subscription(JointState, self.answer_topic, self._on_answer, 100)
            self.create_timer(WATCHDOG_S, self._watchdog, clock=steady)
        else:
            self.timed = TimedSchedule(timed_order(source), opts.rate)
            self.create_timer(TIMED_TICK_S, self._tick, clock=steady)
        self.get_logger().info(
            f'replaying {source.path} ({"lockstep" if opts.lockstep else f"rate {opts.rate}"}): '
            f'{len(source.messages)} messages on {len(source.topics)} topics'
        )

    # ---------------------------------------------------------------- start-up
    def _ready(self) -> bool:
        """Every reader in the graph is matched (messages sent before a best-effort reader
        matched are lost for it), and the step topic has its readers."""
        for name, pub in self.pubs.items():
            if pub.get_subscription_count() < self.count_subscribers(name):
                return False
        if (
            self.step_name is not None
            and self.pubs[self.step_name].get_subscription_count() < self.opts.wait_subscribers
        ):
            return False
        if (
            self.opts.lockstep
            and self.opts.answers
            and self.count_publishers(self.answer_topic) < self.opts.wait_publishers
        ):
            return False
        return True

    def _started(self) -> bool:
        if self.gate.started:
            return True
        state = self.gate.update(time.monotonic(), self._ready())
        if state == StartGate.START:
            self.get_logger().info('subscribers matched: starting')
            return True
        if state == StartGate.TIMEOUT:
            self._fail(f'not ready after {self.opts.startup_timeout:.0f} s: {self._graph_text()}')
        return False

    def _graph_text(self) -> str:
        parts = [
            f'{name}: {pub.get_subscription_count()} of {self.count_subscribers(name)} '
            'readers matched (QoS incompatible?)'
            for name, pub in self.pubs.items()
            if pub.get_subscription_count() < self.count_subscribers(name)
        ]
        if self.step_name is not None:
            parts.append(
                f'{self.pubs[self.step_name].get_subscription_count()} of '
                f'{self.opts.wait_subscribers} readers on {self.step_name}'
            )
        if self.opts.lockstep and self.opts.answers:
            parts.append(
                f'{self.count_publishers(self.answer_topic)} of {self.opts.wait_publishers} '
                f'writers on {self.answer_topic}'
            )
        return ', '.join(parts)

    def _fail(self, text: str) -> None:
        self.get_logger().error(text)
        self.exit_code = 2
        self.done = True

    def _finish(self) -> None:
        for pub in self.pubs.values():
            pub.wait_for_all_acked(timeout=_duration(1.0))
        self.get_logger().info(
            f'replay finished: {self.published} messages in {self.gate.elapsed(time.monotonic()):.2f} s'
        )
        self.done = True

    def _publish(self, msg: ReplayMessage) -> None:
        self.pubs[msg.topic].publish(msg.data)
        self.published += 1

    # ---------------------------------------------------------------- timed
    def _tick(self) -> None:
        if self.done or not self._started():
            return
        for msg in self.timed.due(self.gate.elapsed(time.monotonic())):
            self._publish(msg)
        if self.timed.done:
            self._finish()

    # ---------------------------------------------------------------- lockstep
    def _on_answer(self, msg: JointState) -> None:
        if self.lockstep.answer(stamp_to_ns(msg.header.stamp), msg.name):
            self._advance()

    def _advance(self) -> None:
        """Publish batches until one ends with a step that awaits answers, or all are out."""
        while (batch := self.lockstep.release(time.monotonic())) is not None:
            for msg in batch.messages:
                self._publish(msg)
            if self.lockstep.waiting is not None:
                return
            if batch.step is not None:  # --answers 0: pace by the readers' acks
                for pub in self.pubs.values():
                    pub.wait_for_all_acked(timeout=_duration(self.opts.answer_timeout))
        if self.lockstep.done:
            self._finish()

    def _watchdog(self) -> None:
        if self.done:
            return
        if not self.gate.started:
            if self._started():
                self._advance()
            return
        now = time.monotonic()
        waiting = self.lockstep.waiting
        if waiting is not None and self.lockstep.timed_out(now):
            got = sorted(waiting.got)
            self._fail(
                f'step t={waiting.step.time_ns * 1e-9:.3f} s: {len(got)} of {self.opts.answers} '
                f'answers on {self.answer_topic} after {self.opts.answer_timeout} s '
                f'(got {got or "none"}; is the controller running with use_sim_time?)'
            )
        elif (step := self.lockstep.resend(now)) is not None:
            self._publish(step)
