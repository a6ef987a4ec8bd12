"""When a replay publishes what: the timed order, the lockstep plan with its /clock, and the
schedulers the replay node runs (pure: no rclpy; every method takes the wall time it acts at).

* :func:`timed_order` and :class:`TimedSchedule`: recorded order, each message when the scaled
  wall time since the start reaches its recorded receive time;
* :func:`lockstep_plan` and :class:`LockstepSchedule`: batches in sample-time order, each ending
  with a step message, the next batch released once the step's answers are in (re-sending the
  step meanwhile, giving up after a timeout); a ``/clock`` synthesised where the bag has none;
* :class:`StartGate`: start once the graph has been ready for a settle time, give up after a
  start-up timeout.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from ballplate_common import cdr

from .replay_source import (
    CLOCK_TOPIC,
    CLOCK_TYPE,
    DEFAULT_STEP_TOPIC,
    ReplayMessage,
    ReplayQos,
    ReplaySource,
    ReplayTopic,
)


def _has_clock(source: ReplaySource) -> bool:
    return any(t.type_name == CLOCK_TYPE for t in source.topics.values())


def published_topics(source: ReplaySource, lockstep: bool) -> dict[str, ReplayTopic]:
    """Every topic a replay publishes, by published name: the selected ones and, in lockstep
    without a recorded /clock, the /clock :func:`lockstep_plan` synthesises."""
    topics = dict(source.topics)
    if lockstep and not _has_clock(source):
        topics[CLOCK_TOPIC] = ReplayTopic(CLOCK_TOPIC, CLOCK_TOPIC, CLOCK_TYPE, ReplayQos(depth=10), False)
    return topics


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
    step_name = source.published_name(step_topic)
    has_clock = _has_clock(source)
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
        if msg.rank == 1:  # not /clock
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
            batch.append(ReplayMessage(CLOCK_TOPIC, cdr.encode_clock(step.time_ns), step.log_ns, step.time_ns, -1, 0))
            clock_ns = step.time_ns
        batch.append(step)
        batches.append(Batch(batch, step.time_ns, step))
    rest = [m for k, m in enumerate(others) if not released[k]]
    if rest:
        batches.append(Batch(rest))
    return batches


# ----------------------------------------------------------------------------- schedulers
class StartGate:
    """Start once the graph has stayed ready (every reader matched) for ``settle_s``; time out
    ``timeout_s`` after ``t0`` if it has not."""

    WAIT, START, TIMEOUT = 'wait', 'start', 'timeout'

    def __init__(self, settle_s: float, timeout_s: float, t0: float):
        self.settle_s, self.timeout_s, self.t0 = settle_s, timeout_s, t0
        self.ready_since: float | None = None
        self.started_at: float | None = None

    @property
    def started(self) -> bool:
        return self.started_at is not None

    def elapsed(self, now: float) -> float:
        """Wall seconds from the start to `now`; only once started."""
        if self.started_at is None:
            raise RuntimeError('the replay has not started: no time since its start')
        return now - self.started_at

    def update(self, now: float, ready: bool) -> str:
        """START the first time the graph has been ready for settle_s (and on every call after);
        TIMEOUT once past the start-up timeout without starting; else WAIT."""
        if self.started:
            return self.START
        if ready:
            if self.ready_since is None:
                self.ready_since = now
            if now - self.ready_since >= self.settle_s:
                self.started_at = now
                return self.START
        else:
            self.ready_since = None  # a reader that went away: settle again
        return self.TIMEOUT if now - self.t0 > self.timeout_s else self.WAIT


class TimedSchedule:
    """The timed replay: a message is due once ``rate`` times the wall time since the start has
    reached its receive time relative to the first message's."""

    def __init__(self, order: list[ReplayMessage], rate: float):
        if not rate > 0.0:
            raise ValueError(f'rate must be > 0, got {rate!r}')
        self.order, self.rate = order, rate
        self.next = 0

    @property
    def done(self) -> bool:
        return self.next >= len(self.order)

    def due(self, elapsed_s: float) -> list[ReplayMessage]:
        """The messages not yet released whose time has come, `elapsed_s` wall seconds in."""
        if self.done:
            return []
        t0 = self.order[0].log_ns
        elapsed_ns = elapsed_s * self.rate * 1e9
        start = self.next
        while self.next < len(self.order) and self.order[self.next].log_ns - t0 <= elapsed_ns:
            self.next += 1
        return self.order[start : self.next]


@dataclass
class Waiting:
    """A step published and not yet answered."""

    step: ReplayMessage
    sent: float  #: wall time it was last (re-)sent
    first: float  #: wall time it was first sent
    got: set[str]  #: distinct joint names answered so far


class LockstepSchedule:
    """Releases :func:`lockstep_plan`'s batches one at a time; after a step, the next batch only
    once ``answers`` distinct joints have answered it (with ``answers`` 0 the node paces by its
    readers' acknowledgements instead, and the schedule does not wait)."""

    def __init__(self, batches: list[Batch], answers: int, answer_timeout_s: float, resend_period_s: float):
        if answers < 0:
            raise ValueError(f'answers must be >= 0, got {answers!r}')
        self.batches, self.answers = batches, answers
        self.answer_timeout_s, self.resend_period_s = answer_timeout_s, resend_period_s
        self.next = 0
        self.waiting: Waiting | None = None

    @property
    def done(self) -> bool:
        return self.waiting is None and self.next >= len(self.batches)

    def release(self, now: float) -> Batch | None:
        """The next batch to publish, None while a step awaits its answers or when all are out."""
        if self.waiting is not None or self.next >= len(self.batches):
            return None
        batch = self.batches[self.next]
        self.next += 1
        if batch.step is not None and self.answers:
            self.waiting = Waiting(batch.step, now, now, set())
        return batch

    def answer(self, stamp_ns: int, names: Iterable[str]) -> bool:
        """An answer stamped `stamp_ns` for `names`; True when it completes the awaited step
        (then :meth:`release` gives the next batch). Answers to other stamps are ignored."""
        if self.waiting is None or stamp_ns != self.waiting.step.time_ns:
            return False
        self.waiting.got.update(names)
        if len(self.waiting.got) >= self.answers:
            self.waiting = None
            return True
        return False

    def timed_out(self, now: float) -> bool:
        """The awaited step has had no complete answer for answer_timeout_s since first sent."""
        return self.waiting is not None and now - self.waiting.first > self.answer_timeout_s

    def resend(self, now: float) -> ReplayMessage | None:
        """The awaited step again if resend_period_s has passed since it was last sent."""
        if self.waiting is None or now - self.waiting.sent <= self.resend_period_s:
            return None
        self.waiting.sent = now
        return self.waiting.step
