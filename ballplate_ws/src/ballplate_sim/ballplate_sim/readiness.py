"""When the simulator's graph is ready to start: the topics it must hear from, and how many.

The plant starts only once the graph listens and answers (a ball released before the controllers
are up rolls away under zero torque; a reader that has not matched yet misses the first samples).
What "the graph" is comes from data: the parameters ``wait_for.readers`` and ``wait_for.writers``,
entries ``"TOPIC:COUNT"`` (``"plate/joint_states:4"``, ``"/clock:4"``; ``"plate/effort_command:2"``),
which a graph description (ballplate_bringup.graphs) derives from the nodes it starts. Each listed
topic must have at least COUNT readers (writers). Topics resolve as the node's own topics do
(relative names in its namespace, remappings applied); the node passes its resolver in.

With both lists empty, ``legacy_needs`` keeps the rule the simulator had before the lists, from
``wait_for_subscribers`` and ``wait_for_command_publishers``, so a command line written for it
still starts the same graph.

Pure Python, no rclpy: the node counts endpoints and asks ``unmet``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

from ballplate_common import interfaces as itf

READERS = 'readers'
WRITERS = 'writers'


@dataclass(frozen=True)
class Need:
    """``topic`` must have at least ``count`` ``kind`` (READERS or WRITERS)."""

    kind: str
    topic: str
    count: int

    def __str__(self) -> str:
        return f'{self.topic}:{self.count} {self.kind}'


def parse_needs(
    entries: Iterable[str], kind: str, parameter: str, resolve: Callable[[str], str] = lambda topic: topic
) -> list[Need]:
    """``"TOPIC:COUNT"`` entries -> Needs of ``kind``, topics through ``resolve``.

    An empty entry is skipped (rclpy types an empty string array by a ``['']`` default, as the
    recorder's lists do). Raises ValueError naming the parameter and the entry: no ``:``, an
    empty topic, a COUNT that is not an integer or is negative, a topic ``resolve`` rejects
    (it raises ValueError), or a topic listed twice (after resolution: ``ball/state`` and
    ``/ball/state`` are one topic in the root namespace).
    """
    needs: list[Need] = []
    for entry in entries:
        if not entry.strip():
            continue
        topic, colon, count = entry.strip().rpartition(':')
        topic = topic.strip()
        if not colon or not topic:
            raise ValueError(f'{parameter}: {entry!r} is not TOPIC:COUNT')
        try:
            n = int(count)
        except ValueError:
            raise ValueError(f'{parameter}: {entry!r}: COUNT {count.strip()!r} is not an integer') from None
        if n < 0:
            raise ValueError(f'{parameter}: {entry!r}: COUNT must be >= 0')
        try:
            name = resolve(topic)
        except ValueError as exc:
            raise ValueError(f'{parameter}: {entry!r}: {exc}') from None
        if any(need.topic == name for need in needs):
            raise ValueError(f'{parameter}: {entry!r}: {name} is listed twice')
        needs.append(Need(kind, name, n))
    return needs


def legacy_needs(
    readers: int,
    writers: int,
    *,
    lockstep: bool,
    publishes_ball_state: bool,
    truth_differs: bool,
    estimate_topic: str | None,
    vision_beside: bool,
) -> list[Need]:
    """The rule of ``wait_for_subscribers`` (readers) and ``wait_for_command_publishers``
    (writers), for a graph that gives no wait lists; topics unresolved (itf names).

    * plate/joint_states has ``readers`` readers and plate/effort_command ``writers`` writers;
    * every stream the run is judged by has its readers too (the recorder discovers topics one at
      a time: joint_states alone being subscribed does not mean /clock is): ball/state, when the
      simulator publishes it, ``readers`` (less one when ``vision_beside``), /clock in lockstep
      ``readers``, ground truth (when it differs from ball/state) 1 when readers > 2 (a recorder);
    * when the simulator waits for vision estimates (``estimate_topic``): the vision node reads
      camera/image_raw and writes the estimates.

    ``vision_beside``: a vision node runs beside a simulator that publishes ball/state (camera
    open loop); it is one of the joint_states and /clock readers but does not read ball/state.
    The node can only guess it (a reader of its frames); a graph description that knows it
    passes the wait lists instead, and this guess goes once nothing uses this rule.
    """
    needs = [Need(READERS, itf.TOPIC_JOINT_STATES, readers), Need(WRITERS, itf.TOPIC_EFFORT_COMMAND, writers)]
    if publishes_ball_state:
        needs.append(Need(READERS, itf.TOPIC_BALL_STATE, max(0, readers - (1 if vision_beside else 0))))
    if lockstep:
        needs.append(Need(READERS, '/clock', readers))
    if truth_differs and readers > 2:
        needs.append(Need(READERS, itf.TOPIC_GROUND_TRUTH, 1))
    if estimate_topic is not None:
        needs += [Need(READERS, itf.TOPIC_IMAGE, 1), Need(WRITERS, estimate_topic, 1)]
    return needs


def unmet(needs: Sequence[Need], count: Callable[[str, str], int]) -> list[tuple[Need, int]]:
    """The needs not met, each with the count seen: ``count(kind, topic)``. Empty: ready."""
    out = []
    for need in needs:
        have = count(need.kind, need.topic)
        if have < need.count:
            out.append((need, have))
    return out


def describe_unmet(missing: Sequence[tuple[Need, int]]) -> str:
    """'plate/joint_states has 2 of 4 readers; ...' for the log of a graph that never got ready."""
    return '; '.join(f'{need.topic} has {have} of {need.count} {need.kind}' for need, have in missing)


def count_endpoints(endpoints: Iterable[tuple[str, str]], observers: Iterable[str], namespace: str = '/') -> int:
    """The endpoints ``(node namespace, node name)`` that count, those of ``observers`` left out.

    An observer is a node name in ``namespace`` (the simulator's: ``viewer``) or a fully
    qualified one (``/rig/viewer``)."""
    ns = namespace.rstrip('/')
    left_out = {o if o.startswith('/') else f'{ns}/{o}' for o in observers}
    return sum(1 for node_ns, name in endpoints if f'{node_ns.rstrip("/")}/{name}' not in left_out)
