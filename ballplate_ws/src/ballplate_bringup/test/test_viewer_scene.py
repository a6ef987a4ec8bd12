"""The viewer's pure core (ballplate_bringup.viewer_scene): the expected numbers are worked by hand."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ballplate_bringup import viewer_scene as vs
from ballplate_common import cdr
from ballplate_common.camera_geometry import plate_rotation


def rotate(q, v):
    """v rotated by the unit quaternion q = (x, y, z, w): v + 2 w (u x v) + 2 u x (u x v)."""
    u, w = np.array(q[:3]), q[3]
    v = np.asarray(v, dtype=float)
    return v + 2 * w * np.cross(u, v) + 2 * np.cross(u, np.cross(u, v))


def test_plate_quaternion_by_hand():
    # about x only: (sin 0.05, 0, 0, cos 0.05)
    assert vs.plate_quaternion(0.1, 0.0) == pytest.approx((0.04997916927, 0.0, 0.0, 0.99875026039), abs=1e-11)
    # about y only, negative: (0, sin -0.1, 0, cos 0.1)
    assert vs.plate_quaternion(0.0, -0.2) == pytest.approx((0.0, -0.09983341665, 0.0, 0.99500416528), abs=1e-11)
    # both a quarter turn: every half-angle sine and cosine is 1/sqrt 2, so each product is 1/2;
    # Rx(90) Ry(90) takes x -> y, y -> z, z -> x (Ry(90): z -> x, x -> -z; Rx(90): -z -> y, y -> z)
    q = vs.plate_quaternion(math.pi / 2, math.pi / 2)
    assert q == pytest.approx((0.5, 0.5, 0.5, 0.5), abs=1e-12)
    assert rotate(q, (1, 0, 0)) == pytest.approx((0, 1, 0), abs=1e-12)
    assert rotate(q, (0, 1, 0)) == pytest.approx((0, 0, 1), abs=1e-12)
    assert rotate(q, (0, 0, 1)) == pytest.approx((1, 0, 0), abs=1e-12)


@pytest.mark.parametrize('theta', [(0.03, -0.05), (-0.2, 0.11), (0.0, 0.0)])
def test_plate_quaternion_is_eq_2(theta):
    """The same rotation as the model's R_1^0 (ballplate_common.camera_geometry), and unit length."""
    q = vs.plate_quaternion(*theta)
    assert sum(c * c for c in q) == pytest.approx(1.0)
    for v in np.eye(3):
        assert rotate(q, v) == pytest.approx(plate_rotation(*theta) @ v, abs=1e-12)


def test_trail_is_a_ring_of_the_newest_points():
    trail = vs.Trail(3)
    assert trail.points() == [] and len(trail) == 0
    trail.add(1, 1)
    trail.add(2, 2)
    assert trail.points() == [(1, 1), (2, 2)]
    trail.add(3, 3)
    trail.add(float('nan'), 0.0)  # a lost ball leaves no point
    trail.add(4, 4)
    trail.add(5, 5)
    assert trail.points() == [(3, 3), (4, 4), (5, 5)] and len(trail) == 3
    trail.clear()
    assert trail.points() == []
    with pytest.raises(ValueError):
        vs.Trail(1)


def test_a_trail_converts_each_point_once_as_it_arrives():
    made = []

    def convert(x, y):
        made.append((x, y))
        return f'{x},{y}'

    trail = vs.Trail(3, convert)
    for k in range(1, 6):
        trail.add(k, -k)
    trail.add(float('nan'), 0.0)
    assert trail.converted() == ['3.0,-3.0', '4.0,-4.0', '5.0,-5.0']  # oldest first, as points()
    assert trail.points() == [(3, -3), (4, -4), (5, -5)]
    assert trail.converted() == trail.converted() and len(made) == 5  # none made again, none for NaN
    with pytest.raises(ValueError):
        vs.Trail(3).converted()


def scene_state(convert=None) -> vs.SceneState:
    state = vs.SceneState(trail_points=4, plate_half_size=0.15, ball_radius=0.013, convert=convert)
    state.on_joints(10, ('plate_x', 'plate_y'), (0.1, -0.2))
    for k, (x, y) in enumerate([(0.01, 0.0), (0.02, -0.01), (0.03, -0.02), (0.04, -0.03), (0.05, -0.04)]):
        state.on_ball(20 + k, x, y)
    state.on_reference('x', 0.06)
    state.on_reference('y', -0.05)
    return state


def test_scene_entities_by_hand():
    entities = {e.id: e for e in vs.scene_entities(scene_state())}
    assert set(entities) == {'plate', 'ball', 'trail', 'reference'}  # one reference point: no path yet
    assert all(e.frame == 'plate' for e in entities.values())
    (plate,) = entities['plate'].primitives
    # a 0.3 m square (twice the 0.15 m half-size), 8 mm thick, its top at z = 0: centre at -4 mm
    assert plate.size == pytest.approx((0.3, 0.3, 0.008))
    assert plate.centre == pytest.approx((0.0, 0.0, -0.004))
    (ball,) = entities['ball'].primitives
    # the newest ball/state, its centre one radius above the surface; diameter 26 mm
    assert ball.centre == pytest.approx((0.05, -0.04, 0.013))
    assert ball.size == pytest.approx((0.026, 0.026, 0.026))
    (trail,) = entities['trail'].primitives
    # the newest 4 of 5 points, oldest first, 1 mm above the surface
    assert np.array(trail.points) == pytest.approx(
        np.array(((0.02, -0.01, 0.001), (0.03, -0.02, 0.001), (0.04, -0.03, 0.001), (0.05, -0.04, 0.001)))
    )
    (ref,) = entities['reference'].primitives
    assert ref.centre == pytest.approx((0.06, -0.05, 0.001))


def test_reference_path_grows_with_each_pair():
    state = scene_state()
    state.on_reference('x', 0.07)
    state.on_reference('y', -0.06)
    (path,) = {e.id: e for e in vs.scene_entities(state)}['reference_path'].primitives
    assert np.array(path.points) == pytest.approx(np.array(((0.06, -0.05, 0.001), (0.07, -0.06, 0.001))))


def test_forgotten_trails_start_again_from_the_next_sample():
    state = scene_state()
    state.on_reference('x', 0.07)
    state.on_reference('y', -0.06)
    assert len(state.trail) == 4 and len(state.reference_path) == 2
    state.forget_trails()  # the viewer stopped reading while nobody watched
    assert len(state.trail) == 0 and len(state.reference_path) == 0
    assert state.trail.capacity == 4 and state.ball == (0.05, -0.04)  # the last state stays
    state.on_ball(30, 0.0, 0.01)
    assert 'trail' not in {e.id for e in vs.scene_entities(state)}  # one point: no line yet
    state.on_ball(31, 0.001, 0.011)
    (trail,) = {e.id: e for e in vs.scene_entities(state)}['trail'].primitives
    assert np.array(trail.points)[:, :2] == pytest.approx(np.array(((0.0, 0.01), (0.001, 0.011))))


def test_transforms_by_hand():
    world_plate, plate_ball = vs.transforms(scene_state())
    assert (world_plate.parent, world_plate.child) == ('world', 'plate')
    assert world_plate.translation == (0.0, 0.0, 0.0)
    # a = 0.05, b = -0.1: (sin a cos b, cos a sin b, sin a sin b, cos a cos b)
    sa, ca, sb, cb = math.sin(0.05), math.cos(0.05), math.sin(-0.1), math.cos(-0.1)
    assert world_plate.rotation == pytest.approx((sa * cb, ca * sb, sa * sb, ca * cb))
    assert world_plate.rotation == pytest.approx((0.04972948, -0.09970865, -0.00498959, 0.99376067), abs=1e-8)
    assert (plate_ball.parent, plate_ball.child) == ('plate', 'ball')
    assert plate_ball.translation == pytest.approx((0.05, -0.04, 0.013))


def test_before_any_ball_only_the_plate_is_drawn():
    state = vs.SceneState()
    assert [e.id for e in vs.scene_entities(state)] == ['plate']
    assert [(t.parent, t.child) for t in vs.transforms(state)] == [('world', 'plate')]
    assert state.stamp_ns == 0


def test_the_foxglove_messages_encode():
    state = scene_state()
    update, tf = vs.scene_update(state), vs.frame_transforms(state)
    assert len(update.encode()) > 100 and len(tf.encode()) > 50
    for name in ('id: "plate"', 'id: "ball"', 'id: "trail"', 'z: -0.004'):
        assert name in repr(update)
    assert 'child_frame_id: "ball"' in repr(tf)
    # the trails' Point3 kept from their samples (the viewer's) give the same bytes
    cached = vs.scene_update(scene_state(convert=vs.lifted_point3))
    assert cached.encode() == update.encode()
    assert 'x: 0.02' in repr(cached) and 'z: 0.001' in repr(cached)


def test_schema_of_a_ros_type_is_its_full_definition():
    name, encoding, data = vs.ros2msg_schema('geometry_msgs/msg/PointStamped')
    text = data.decode()
    assert (name, encoding) == ('geometry_msgs/msg/PointStamped', 'ros2msg')
    # the type's own fields first, then each dependency once after rosbag2's delimiter
    assert text.splitlines()[0].startswith('#') or 'std_msgs/Header header' in text.splitlines()[0]
    assert 'Point point' in text
    assert text.count('MSG: std_msgs/Header') == 1 and text.count('MSG: geometry_msgs/Point\n') == 1
    assert 'MSG: builtin_interfaces/Time' in text
    with pytest.raises(vs.SchemaNotFound):
        vs.ros2msg_schema('no_such_msgs/msg/Nothing')


def test_goals_in_cdr_and_json():
    assert vs.parse_goal('cdr', cdr.encode_point_stamped(0, 'plate', (0.05, -0.03, 0.0))) == (0.05, -0.03)
    text = json.dumps({'header': {'frame_id': 'plate'}, 'point': {'x': -0.1, 'y': 0.02, 'z': 0}})
    assert vs.parse_goal('json', text.encode()) == (-0.1, 0.02)
    assert vs.parse_goal('json', b'{"point": {"x": 0, "y": 0.15}}') == (0.0, 0.15)  # the edge is on the plate


@pytest.mark.parametrize(
    ('encoding', 'data', 'reason'),
    [
        ('cdr', b'\x00\x01\x00\x00' + b'\xff' * 12, 'malformed'),
        ('cdr', cdr.encode_point_stamped(0, '', (float('nan'), 0.0, 0.0)), 'not finite'),
        ('cdr', cdr.encode_point_stamped(0, '', (0.0, 0.16, 0.0)), 'off the plate'),
        ('json', b'{"point": {"x": 0.2, "y": 0}}', 'off the plate'),
        ('json', b'{"point": {"x": "0.1", "y": 0}}', 'numbers'),
        ('json', b'{"point": {"x": true, "y": 0}}', 'numbers'),
        ('json', b'{"pnt": {}}', 'malformed'),
        ('json', b'not json', 'malformed'),
        ('json', b'{"point": {"x": Infinity, "y": 0}}', 'not finite'),
        ('protobuf', b'', 'encoding'),
    ],
)
def test_bad_goals_are_refused_with_a_reason(encoding, data, reason):
    with pytest.raises(ValueError, match=reason):
        vs.parse_goal(encoding, data)
