"""Graph census: which nodes a recorded graph held, against the run's own (pure, no rclpy).

Two runs that drew the same ROS_DOMAIN_ID share one graph and each records the other's topics.
The recorder watches the graph's node names during the run (``graph.expected_nodes``) and
writes what it saw into the bag's ``ballplate_graph`` metadata record, so the bag itself says
whether it holds only its own graph. A node is *foreign* when its name is not expected, or when
an expected name is held by more than one node at once (a second ``/sim``).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, field

METADATA_NAME = 'ballplate_graph'


def full_name(name: str, namespace: str = '/') -> str:
    """'/ns/name' from rcl's (name, namespace) pair; '/name' in the root namespace."""
    namespace = '/' + namespace.strip('/') if namespace.strip('/') else ''
    return f'{namespace}/{name}'


def normalise(expected: str) -> str:
    """An expected node as given ('sim', '/sim', '/ns/sim') -> its full name."""
    expected = expected.strip()
    if not expected:
        raise ValueError('empty node name in graph.expected_nodes')
    return '/' + expected.lstrip('/')


@dataclass
class GraphCensus:
    """``observe`` every poll of the graph; ``foreign`` lists what did not belong, once each."""

    expected: frozenset[str]
    seen: set[str] = field(default_factory=set)
    foreign: dict[str, str] = field(default_factory=dict)  #: full name -> why (first time)

    @classmethod
    def of(cls, expected: Iterable[str], own: str) -> GraphCensus:
        """The census of a run whose nodes are `expected`; the recorder's own name `own` always is."""
        return cls(frozenset({normalise(e) for e in expected} | {normalise(own)}))

    def observe(self, names: Iterable[tuple[str, str]]) -> list[tuple[str, str]]:
        """One poll: (name, namespace) of every node in the graph now. Returns the nodes that
        became foreign in this poll, as (full name, reason)."""
        counts: dict[str, int] = {}
        for name, namespace in names:
            node = full_name(name, namespace)
            counts[node] = counts.get(node, 0) + 1
        new = []
        for node, count in sorted(counts.items()):
            self.seen.add(node)
            if node in self.foreign:
                continue
            if node not in self.expected:
                reason = 'not a node of this run'
            elif count > 1:
                reason = f'{count} nodes of this name at once'
            else:
                continue
            self.foreign[node] = reason
            new.append((node, reason))
        return new

    def metadata(self) -> dict[str, str]:
        """The ``ballplate_graph`` record: JSON lists (and the reasons as a JSON object)."""
        return {
            'expected': json.dumps(sorted(self.expected)),
            'seen': json.dumps(sorted(self.seen)),
            'foreign': json.dumps(sorted(self.foreign)),
            'reasons': json.dumps(dict(sorted(self.foreign.items()))),
        }


def read_metadata(record: dict[str, str] | None) -> dict | None:
    """A bag's ``ballplate_graph`` record back as lists; None when the bag has none (no census
    was asked for, or the recorder predates it)."""
    if not record:
        return None
    try:
        return {
            'expected': list(json.loads(record.get('expected', '[]'))),
            'seen': list(json.loads(record.get('seen', '[]'))),
            'foreign': list(json.loads(record.get('foreign', '[]'))),
            'reasons': dict(json.loads(record.get('reasons', '{}'))),
        }
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{METADATA_NAME} metadata is not the recorder's JSON: {exc}") from None
