"""The viewer's pure core (no rclpy): what the 3D scene shows, the transform tree, the ball's trail
and the ros2msg schema of a passed-through topic.

Frames (docs/viewer.md): ``world`` at the pivot, z up; ``plate`` the world rotated by
R_1^0 = Rx(theta_x) Ry(theta_y) (eq. 2, ballplate_common.camera_geometry), its top surface at
z = 0; ``ball`` the ball centre, at [x, y, r] in ``plate`` (eq. 6 with h = 0). The ball state and
the reference are plate-frame coordinates (interfaces: ball/state frame ``plate``), so the ball,
its trail and the reference path are drawn in ``plate`` and move with it.

:func:`plate_quaternion` is eq. 2 as a unit quaternion qx(theta_x) * qy(theta_y); :class:`Trail`
a fixed-size ring buffer of plate points; :class:`SceneState` what the node last heard, and
:func:`scene_entities` / :func:`transforms` what is drawn, as numbers, and
:func:`scene_update` / :func:`frame_transforms` the same as Foxglove messages.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import NamedTuple

from ballplate_common import interfaces as itf
from ballplate_common.metrics import DEFAULT_PLATE_HALF_SIZE_M
from ballplate_common.params import PlantParams

SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
PLATE_THICKNESS_M = 0.008  #: drawn only (the model's plate is a plane)
#: RGBA of each drawn thing
PLATE_RGBA = (0.62, 0.64, 0.68, 0.9)
BALL_RGBA = (0.90, 0.33, 0.10, 1.0)
TRAIL_RGBA = (0.20, 0.55, 0.95, 1.0)
REFERENCE_RGBA = (0.20, 0.75, 0.30, 1.0)
LINE_LIFT_M = 0.001  #: the trail and the reference path are drawn this far above the surface


class SchemaNotFound(LookupError):
    pass


@functools.cache
def ros2msg_schema(type_name: str) -> tuple[str, str, bytes]:
    """(name, encoding, data) of the schema a Foxglove channel of ROS type `type_name`
    (``pkg/msg/Type``) carries: the concatenated .msg text that rosbag2 stores in a bag
    (ballplate_record.mcap_rosbag.full_message_definition), encoding ``ros2msg``. Raises
    SchemaNotFound when the type's .msg files are not installed."""
    from ballplate_record.mcap_rosbag import DefinitionNotFound, full_message_definition

    try:
        text = full_message_definition(type_name)
    except DefinitionNotFound as exc:
        raise SchemaNotFound(str(exc)) from None
    return type_name, SCHEMA_ENCODING, text.encode('utf-8')


def plate_quaternion(theta_x: float, theta_y: float) -> tuple[float, float, float, float]:
    """R_1^0 = Rx(theta_x) Ry(theta_y) as (x, y, z, w): qx * qy with qx = (sin a, 0, 0, cos a),
    qy = (0, sin b, 0, cos b), a = theta_x / 2, b = theta_y / 2, so
    q = (sin a cos b, cos a sin b, sin a sin b, cos a cos b)."""
    sa, ca = math.sin(0.5 * theta_x), math.cos(0.5 * theta_x)
    sb, cb = math.sin(0.5 * theta_y), math.cos(0.5 * theta_y)
    return (sa * cb, ca * sb, sa * sb, ca * cb)


def ball_centre_in_plate(x: float, y: float, radius: float) -> tuple[float, float, float]:
    """The ball centre in the plate frame: [x, y, r] (the surface at z = 0)."""
    return (float(x), float(y), float(radius))


class Trail:
    """The newest `capacity` plate points (x, y), oldest first: a fixed ring buffer, O(1) per add.

    With `convert`, each point is also kept as ``convert(x, y)``, made once when it is added
    (:meth:`converted`): the viewer keeps the Foxglove Point3 of each sample, so a scene 30 times
    a second does not build 600 of them again each time (it cost ~1 ms a frame)."""

    __slots__ = ('_buf', '_next', '_count', '_convert', '_conv')

    def __init__(self, capacity: int, convert: Callable[[float, float], object] | None = None):
        if capacity < 2:
            raise ValueError(f'a trail needs at least 2 points, got {capacity}')
        self._buf: list[tuple[float, float]] = [(0.0, 0.0)] * capacity
        self._next = 0
        self._count = 0
        self._convert = convert
        self._conv: list[object] = [None] * capacity if convert is not None else []

    @property
    def capacity(self) -> int:
        return len(self._buf)

    def __len__(self) -> int:
        return self._count

    def add(self, x: float, y: float) -> None:
        if not (math.isfinite(x) and math.isfinite(y)):
            return  # a lost ball (NaN) leaves no point
        point = (float(x), float(y))
        self._buf[self._next] = point
        if self._convert is not None:
            self._conv[self._next] = self._convert(*point)
        self._next = (self._next + 1) % len(self._buf)
        self._count = min(self._count + 1, len(self._buf))

    def clear(self) -> None:
        self._next = self._count = 0

    def _ordered(self, buf: list) -> list:
        if self._count < len(buf):
            return buf[self._next - self._count : self._next]
        return buf[self._next :] + buf[: self._next]

    def __iter__(self) -> Iterator[tuple[float, float]]:
        return iter(self._ordered(self._buf))

    def points(self) -> list[tuple[float, float]]:
        return self._ordered(self._buf)

    def converted(self) -> list:
        """``convert(x, y)`` of each point, oldest first (ValueError without a `convert`)."""
        if self._convert is None:
            raise ValueError('this trail keeps no converted points (no convert given)')
        return self._ordered(self._conv)


@dataclass
class SceneState:
    """What the viewer last heard of the graph, and the trails; fed by the node's callbacks."""

    trail_points: int = 300
    plate_half_size: float = DEFAULT_PLATE_HALF_SIZE_M
    ball_radius: float = PlantParams().r
    theta: tuple[float, float] = (0.0, 0.0)  #: (theta_x, theta_y), rad
    joints_stamp_ns: int = 0
    ball: tuple[float, float] | None = None  #: plate frame, m; None until the first ball/state
    ball_stamp_ns: int = 0
    reference: dict[str, float] = field(default_factory=dict)  #: axis -> x_d, m
    #: kept with each trail point (Trail's convert): the viewer's lifted_point3
    convert: Callable[[float, float], object] | None = None
    #: the camera's frustum and its frame's transform, while a camera runs (viewer_camera)
    camera: tuple[Entity, Transform] | None = None
    trail: Trail = field(init=False)
    reference_path: Trail = field(init=False)

    def __post_init__(self) -> None:
        self.trail = Trail(self.trail_points, self.convert)
        self.reference_path = Trail(self.trail_points, self.convert)

    def forget_trails(self) -> None:
        """Empty trails: the viewer stopped reading while nobody watched, and a trail joining the
        samples across that gap would draw a path the ball never took."""
        self.trail = Trail(self.trail_points, self.convert)
        self.reference_path = Trail(self.trail_points, self.convert)

    def on_joints(self, stamp_ns: int, names: tuple, positions: tuple) -> None:
        """A plate/joint_states sample: the angles of plate_x and plate_y (others ignored)."""
        angles = dict(zip(names, positions, strict=False))
        self.theta = (
            float(angles.get(itf.JOINT_X, self.theta[0])),
            float(angles.get(itf.JOINT_Y, self.theta[1])),
        )
        self.joints_stamp_ns = stamp_ns

    def on_ball(self, stamp_ns: int, x: float, y: float) -> None:
        self.ball = (float(x), float(y))
        self.ball_stamp_ns = stamp_ns
        self.trail.add(x, y)

    def on_reference(self, axis: str, value: float) -> None:
        """reference/<axis>'s x_d; a point of the reference path once both axes have one, added
        with the y axis's sample (the two arrive as a pair per stamp)."""
        self.reference[axis] = float(value)
        if axis == itf.AXES[-1] and all(a in self.reference for a in itf.AXES):
            self.reference_path.add(self.reference['x'], self.reference['y'])

    @property
    def stamp_ns(self) -> int:
        return max(self.joints_stamp_ns, self.ball_stamp_ns)


# ----------------------------------------------------------------------------- the scene, as numbers
class Box(NamedTuple):
    centre: tuple[float, float, float]
    size: tuple[float, float, float]
    rgba: tuple[float, float, float, float]


class Sphere(NamedTuple):
    centre: tuple[float, float, float]
    size: tuple[float, float, float]
    rgba: tuple[float, float, float, float]


class Line(NamedTuple):
    points: tuple[tuple[float, float, float], ...]
    rgba: tuple[float, float, float, float]


class Entity(NamedTuple):
    """One scene entity, drawn in ``frame`` (frame-locked: tilted with the newest transform)."""

    id: str
    frame: str
    primitives: tuple[Box | Sphere | Line, ...]


class Transform(NamedTuple):
    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]  #: (x, y, z, w)


def _lifted(points: list[tuple[float, float]]) -> tuple[tuple[float, float, float], ...]:
    return tuple((x, y, LINE_LIFT_M) for x, y in points)


def scene_entities(state: SceneState, with_points: bool = True) -> list[Entity]:
    """The 3D scene: the plate (a box of the plate's size, its top at z = 0 of ``plate``), the
    ball (a sphere of the ball's diameter at its centre), its trail and the reference path (line
    strips, once two points are there), the current reference point (a small sphere) and, while a
    camera runs, its frustum (in the camera's frame).
    `with_points` False: the two lines without their points (scene_update takes them from the
    trails' converted points)."""
    side = 2.0 * state.plate_half_size
    diameter = 2.0 * state.ball_radius
    frame = itf.PLATE_FRAME
    out = [
        Entity(
            'plate',
            frame,
            (Box((0.0, 0.0, -0.5 * PLATE_THICKNESS_M), (side, side, PLATE_THICKNESS_M), PLATE_RGBA),),
        )
    ]
    if state.ball is not None:
        centre = ball_centre_in_plate(*state.ball, state.ball_radius)
        out.append(Entity('ball', frame, (Sphere(centre, (diameter,) * 3, BALL_RGBA),)))
    for name, trail, rgba in (
        ('trail', state.trail, TRAIL_RGBA),
        ('reference_path', state.reference_path, REFERENCE_RGBA),
    ):
        if len(trail) >= 2:
            out.append(Entity(name, frame, (Line(_lifted(trail.points()) if with_points else (), rgba),)))
    if all(a in state.reference for a in itf.AXES):
        marker = 0.4 * diameter
        centre = (state.reference['x'], state.reference['y'], LINE_LIFT_M)
        out.append(Entity('reference', frame, (Sphere(centre, (marker,) * 3, REFERENCE_RGBA),)))
    if state.camera is not None:
        out.append(state.camera[0])
    return out


def transforms(state: SceneState) -> list[Transform]:
    """The transform tree: world -> plate (the plate's rotation, eq. 2), plate -> ball (the ball
    centre, once a ball/state arrived), world -> the camera's frame while a camera runs."""
    out = [Transform(itf.WORLD_FRAME, itf.PLATE_FRAME, (0.0, 0.0, 0.0), plate_quaternion(*state.theta))]
    if state.ball is not None:
        centre = ball_centre_in_plate(*state.ball, state.ball_radius)
        out.append(Transform(itf.PLATE_FRAME, itf.BALL_FRAME, centre, (0.0, 0.0, 0.0, 1.0)))
    if state.camera is not None:
        out.append(state.camera[1])
    return out


# ----------------------------------------------------------------------------- Foxglove messages
LINE_THICKNESS_PX = 2.0


def _time(ns: int):
    from foxglove.messages import Timestamp

    sec, nsec = divmod(max(int(ns), 0), 1_000_000_000)
    return Timestamp(sec=sec, nsec=nsec)


def _color(rgba: tuple[float, float, float, float]):
    from foxglove.messages import Color

    return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _vector(v: tuple[float, float, float]):
    from foxglove.messages import Vector3

    return Vector3(x=v[0], y=v[1], z=v[2])


def _pose(centre: tuple[float, float, float] = (0.0, 0.0, 0.0)):
    from foxglove.messages import Pose, Quaternion

    return Pose(position=_vector(centre), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))


def scene_update(state: SceneState):
    """:func:`scene_entities` as a foxglove SceneUpdate, stamped with the newest sample's stamp."""
    from foxglove.messages import (
        CubePrimitive,
        LinePrimitive,
        LinePrimitiveLineType,
        Point3,
        SceneEntity,
        SceneUpdate,
        SpherePrimitive,
    )

    stamp = _time(state.stamp_ns)
    entities = []
    cached = state.convert is lifted_point3
    trails = {'trail': state.trail, 'reference_path': state.reference_path} if cached else {}
    for entity in scene_entities(state, with_points=not cached):
        kinds: dict[str, list] = {'cubes': [], 'spheres': [], 'lines': []}
        for prim in entity.primitives:
            if isinstance(prim, Box):
                kinds['cubes'].append(
                    CubePrimitive(pose=_pose(prim.centre), size=_vector(prim.size), color=_color(prim.rgba))
                )
            elif isinstance(prim, Sphere):
                kinds['spheres'].append(
                    SpherePrimitive(pose=_pose(prim.centre), size=_vector(prim.size), color=_color(prim.rgba))
                )
            else:
                trail = trails.get(entity.id)
                if trail is not None:
                    points = trail.converted()  # made once per sample, as it arrived
                else:
                    points = [Point3(x=x, y=y, z=z) for x, y, z in prim.points]
                kinds['lines'].append(
                    LinePrimitive(
                        type=LinePrimitiveLineType.LineStrip,
                        pose=_pose(),
                        thickness=LINE_THICKNESS_PX,
                        scale_invariant=True,
                        points=points,
                        color=_color(prim.rgba),
                    )
                )
        entities.append(
            SceneEntity(
                timestamp=stamp,
                frame_id=entity.frame,
                id=entity.id,
                frame_locked=True,
                cubes=kinds['cubes'],
                spheres=kinds['spheres'],
                lines=kinds['lines'],
            )
        )
    return SceneUpdate(entities=entities)


def lifted_point3(x: float, y: float):
    """A trail point as the Foxglove Point3 scene_update draws: (x, y) lifted LINE_LIFT_M above
    the surface (SceneState's convert, so each is made once)."""
    from foxglove.messages import Point3

    return Point3(x=x, y=y, z=LINE_LIFT_M)


def frame_transforms(state: SceneState):
    """:func:`transforms` as foxglove FrameTransforms, stamped with the newest sample's stamp."""
    from foxglove.messages import FrameTransform, FrameTransforms, Quaternion

    stamp = _time(state.stamp_ns)
    return FrameTransforms(
        transforms=[
            FrameTransform(
                timestamp=stamp,
                parent_frame_id=t.parent,
                child_frame_id=t.child,
                translation=_vector(t.translation),
                rotation=Quaternion(x=t.rotation[0], y=t.rotation[1], z=t.rotation[2], w=t.rotation[3]),
            )
            for t in transforms(state)
        ]
    )


# ----------------------------------------------------------------------------- goals from a client
GOAL_TYPES = frozenset({'geometry_msgs/msg/PointStamped', 'geometry_msgs/PointStamped'})
GOAL_ENCODINGS = ('cdr', 'json')


def parse_goal(encoding: str, data: bytes, plate_half_size: float = DEFAULT_PLATE_HALF_SIZE_M) -> tuple[float, float]:
    """(x, y) of a goal a client published: a geometry_msgs/PointStamped in CDR or in JSON
    (``{"header": ..., "point": {"x": .., "y": .., "z": ..}}``, as Foxglove's Publish panel writes
    it). ValueError, with the reason, for a malformed message, a coordinate that is not a finite
    number, or a point off the plate (|x| or |y| beyond `plate_half_size`)."""
    from ballplate_common import cdr

    if encoding == 'cdr':
        x, y, _ = cdr.decode_point_stamped(bytes(data)).point
    elif encoding == 'json':
        import json

        try:
            msg = json.loads(bytes(data).decode('utf-8'))
            point = msg['point']
            x, y = point['x'], point['y']
        except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
            raise ValueError(f'malformed PointStamped JSON: {type(exc).__name__}: {exc}') from None
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (x, y)):
            raise ValueError(f'goal point x, y must be numbers, got {x!r}, {y!r}')
    else:
        raise ValueError(f'goal encoding {encoding!r} is not one of {", ".join(GOAL_ENCODINGS)}')
    x, y = float(x), float(y)
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f'goal ({x}, {y}) is not finite')
    if max(abs(x), abs(y)) > plate_half_size:
        raise ValueError(f'goal ({x:g}, {y:g}) m is off the plate (|x|, |y| <= {plate_half_size:g} m)')
    return x, y
