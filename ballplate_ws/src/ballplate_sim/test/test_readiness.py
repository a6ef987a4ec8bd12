"""Graph readiness: the wait lists' syntax, the rule without them (by graph shape), the predicate.

The expected needs of each shape are those of scripts/sim.sh as it sets wait_for_subscribers
today: joint_states read by both controllers and the recorder (3), + the vision node with a
camera (4); commands from the two controllers.
"""

import pytest

from ballplate_sim.readiness import (
    READERS,
    WRITERS,
    Need,
    count_endpoints,
    describe_unmet,
    legacy_needs,
    parse_needs,
    unmet,
)


def in_ns(topic: str) -> str:
    """A resolver as a node in namespace /rig would have it."""
    if not topic.replace('/', '').replace('_', '').isalnum():
        raise ValueError(f'{topic!r} is not a valid topic name')
    return topic if topic.startswith('/') else '/rig/' + topic


def test_entries_parse_and_resolve_in_the_nodes_namespace():
    assert parse_needs(
        ['plate/joint_states:4', '/clock:4', ' ball/state : 3 ', ''], READERS, 'wait_for.readers', in_ns
    ) == [Need(READERS, '/rig/plate/joint_states', 4), Need(READERS, '/clock', 4), Need(READERS, '/rig/ball/state', 3)]
    assert parse_needs(['plate/effort_command:2', 'vision/ball/state:0'], WRITERS, 'wait_for.writers') == [
        Need(WRITERS, 'plate/effort_command', 2),
        Need(WRITERS, 'vision/ball/state', 0),
    ]
    assert parse_needs([''], READERS, 'wait_for.readers') == []  # rclpy's typed empty list


@pytest.mark.parametrize(
    'entry, message',
    [
        ('plate/joint_states', "wait_for.readers: 'plate/joint_states' is not TOPIC:COUNT"),
        (':3', "wait_for.readers: ':3' is not TOPIC:COUNT"),
        ('plate/joint_states:', "wait_for.readers: 'plate/joint_states:': COUNT '' is not an integer"),
        ('plate/joint_states:four', "wait_for.readers: 'plate/joint_states:four': COUNT 'four' is not an integer"),
        ('plate/joint_states:2.5', "wait_for.readers: 'plate/joint_states:2.5': COUNT '2.5' is not an integer"),
        ('plate/joint_states:-1', "wait_for.readers: 'plate/joint_states:-1': COUNT must be >= 0"),
        ('plate joint:1', "wait_for.readers: 'plate joint:1': 'plate joint' is not a valid topic name"),
    ],
)
def test_a_bad_entry_is_an_error_naming_it(entry, message):
    with pytest.raises(ValueError) as info:
        parse_needs(['/clock:1', entry], READERS, 'wait_for.readers', in_ns)
    assert str(info.value) == message


def test_a_topic_listed_twice_is_an_error_after_resolution():
    with pytest.raises(ValueError) as info:
        parse_needs(['ball/state:3', '/rig/ball/state:1'], READERS, 'wait_for.readers', in_ns)
    assert str(info.value) == "wait_for.readers: '/rig/ball/state:1': /rig/ball/state is listed twice"


def shape(readers, **kw):
    args = dict(lockstep=True, publishes_ball_state=True, truth_differs=False, estimate_topic=None, vision_beside=False)
    args.update(kw)
    return [(n.kind, n.topic, n.count) for n in legacy_needs(readers, 2, **args)]


R, W = READERS, WRITERS


def test_without_lists_the_lockstep_graph_waits_for_every_stream_the_run_is_judged_by():
    assert shape(3) == [
        (R, 'plate/joint_states', 3),
        (W, 'plate/effort_command', 2),
        (R, 'ball/state', 3),
        (R, '/clock', 3),
    ]
    # a noisy sensor: ground truth differs from ball/state and the recorder (the third reader) reads it
    assert shape(3, truth_differs=True)[-1] == (R, 'ground_truth/ball/state', 1)
    assert shape(2, truth_differs=True) == shape(2)  # two readers: the controllers only


def test_without_lists_real_time_has_no_clock():
    assert shape(3, lockstep=False) == [
        (R, 'plate/joint_states', 3),
        (W, 'plate/effort_command', 2),
        (R, 'ball/state', 3),
    ]


def test_without_lists_the_camera_in_the_loop_waits_for_the_vision_node():
    # the vision node publishes ball/state (the simulator does not) and reads the frames
    assert shape(4, publishes_ball_state=False, truth_differs=True, estimate_topic='ball/state') == [
        (R, 'plate/joint_states', 4),
        (W, 'plate/effort_command', 2),
        (R, '/clock', 4),
        (R, 'ground_truth/ball/state', 1),
        (R, 'camera/image_raw', 1),
        (W, 'ball/state', 1),
    ]


def test_without_lists_the_open_loop_vision_node_is_no_reader_of_ball_state():
    needs = shape(4, estimate_topic='vision/ball/state', vision_beside=True)
    assert needs == [
        (R, 'plate/joint_states', 4),
        (W, 'plate/effort_command', 2),
        (R, 'ball/state', 3),
        (R, '/clock', 4),
        (R, 'camera/image_raw', 1),
        (W, 'vision/ball/state', 1),
    ]
    assert shape(0)[2] == (R, 'ball/state', 0)
    assert shape(0, vision_beside=True)[2] == (R, 'ball/state', 0)  # never a negative count


def test_unmet_lists_each_need_short_of_its_count_with_the_count_seen():
    needs = [Need(R, '/plate/joint_states', 4), Need(W, '/plate/effort_command', 2), Need(R, '/clock', 0)]
    seen = {(R, '/plate/joint_states'): 3, (W, '/plate/effort_command'): 2}
    missing = unmet(needs, lambda kind, topic: seen.get((kind, topic), 0))
    assert missing == [(Need(R, '/plate/joint_states', 4), 3)]
    assert describe_unmet(missing) == '/plate/joint_states has 3 of 4 readers'
    seen[(R, '/plate/joint_states')] = 5  # more than asked is ready too
    assert unmet(needs, lambda kind, topic: seen.get((kind, topic), 0)) == []
    # a count for the wrong kind does not count: writers of joint_states are not its readers
    assert unmet([Need(W, '/plate/joint_states', 1)], lambda kind, topic: seen.get((kind, topic), 0)) == [
        (Need(W, '/plate/joint_states', 1), 0)
    ]


def test_an_observers_endpoints_are_not_counted():
    endpoints = [('/', 'controller_x'), ('/', 'recorder'), ('/', 'viewer'), ('/rig', 'viewer')]
    assert count_endpoints(endpoints, []) == 4
    assert count_endpoints(endpoints, ['viewer']) == 3  # the sim's own namespace: / here
    assert count_endpoints(endpoints, ['viewer'], '/rig') == 3  # the other viewer
    assert count_endpoints(endpoints, ['/rig/viewer', '/viewer']) == 2  # fully qualified
    assert count_endpoints(endpoints, ['recorder', 'viewer']) == 2
