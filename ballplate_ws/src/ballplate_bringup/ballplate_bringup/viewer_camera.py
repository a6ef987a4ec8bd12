"""The viewer's camera core (no rclpy): the camera's pose in the transform tree, its frustum in
the 3D scene and the vision node's detection drawn on the image (docs/viewer.md).

The camera is fixed in ``world`` (the level plate frame at the pivot, z up; it does not tilt with
the plate). Its pose is the camera YAML's (ballplate_common.camera_model): X_cam = R_cw X_world
+ t, so the frame ``camera_optical`` (x right, y down, z along the optical axis, as the image's)
sits at the camera centre c = -R_cw' t, rotated by R_wc = R_cw'.

* :func:`camera_transform`: world -> camera_optical.
* :func:`frustum_entity`: the pinhole's pyramid in ``camera_optical``, apex at the centre, its
  base the image's four outer corners (pixel edges) at the depth where the optical axis meets the
  level plate (0.48 m for the nominal camera); the lens distortion is not drawn.
* :func:`detection_marker`: where the estimate lies in the image: the ball centre the vision
  node reports (plate frame, its z = h + r) through eq. 2 at the plate angles into the world, then
  through the camera model (with distortion) into pixels, and the ball's radius seen at that
  distance (f r / Z). Pixels in Foxglove's convention: (0, 0) is the top-left corner of the
  top-left pixel, half a pixel from OpenCV's (whose pixel centres are whole numbers).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from ballplate_bringup.viewer_scene import Entity, Line, Transform
from ballplate_common import interfaces as itf
from ballplate_common.camera_geometry import plate_rotation_rows
from ballplate_common.camera_model import CameraConfig, CameraModel

FRUSTUM_RGBA = (0.95, 0.80, 0.20, 1.0)
DETECTION_RGBA = (1.0, 0.15, 0.15, 1.0)
FOXGLOVE_PIXEL_OFFSET = 0.5  #: Foxglove pixel = OpenCV pixel + 0.5 (corner vs centre origin)


def rotation_quaternion(R) -> tuple[float, float, float, float]:
    """A proper rotation matrix (rows) as a unit quaternion (x, y, z, w) (Shepperd's method: the
    largest of w, x, y, z computed first, so no division by a small number)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = ((float(v) for v in row) for row in R)
    trace = m00 + m11 + m22
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = ((m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s)
    elif m00 >= m11 and m00 >= m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = (0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s)
    elif m11 >= m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s)
    if q[3] < 0.0:  # the same rotation; w >= 0 for one answer per rotation
        q = (-q[0], -q[1], -q[2], -q[3])
    return q


def camera_transform(config: CameraConfig) -> Transform:
    """world -> camera frame (``config.frame_id``): at the camera centre, rotated by R_cw'."""
    R_cw = config.R_cw
    centre = tuple(float(v) for v in config.centre_world)
    R_wc = [[float(R_cw[j][i]) for j in range(3)] for i in range(3)]
    return Transform(itf.WORLD_FRAME, config.frame_id, centre, rotation_quaternion(R_wc))  # type: ignore[arg-type]


def frustum_depth(config: CameraConfig) -> float:
    """The depth (along the optical axis) at which the axis meets the level plate z = 0, or the
    camera's distance from the pivot when the axis does not point down at it."""
    centre = config.centre_world
    axis_z = float(config.R_cw[2][2])  # the optical axis in the world: R_cw' e_z, its z is R_cw[2][2]
    if axis_z < -1e-6 and centre[2] > 0.0:
        return float(centre[2] / -axis_z)
    return float(math.sqrt(sum(float(c) ** 2 for c in centre))) or 1.0


def image_corners(config: CameraConfig, depth: float) -> list[tuple[float, float, float]]:
    """The image's four outer corners (pixel edges, OpenCV: -0.5 .. width - 0.5) as camera-frame
    points at `depth`, clockwise in the image from the top left (undistorted pinhole rays)."""
    out = []
    for u, v in (
        (-0.5, -0.5),
        (config.width - 0.5, -0.5),
        (config.width - 0.5, config.height - 0.5),
        (-0.5, config.height - 0.5),
    ):
        xn, yn = (u - config.cx) / config.fx, (v - config.cy) / config.fy
        out.append((xn * depth, yn * depth, depth))
    return out


def frustum_entity(config: CameraConfig) -> Entity:
    """The frustum, in the camera's frame: the base (a closed strip through the four corners) and
    the four edges from the apex."""
    corners = image_corners(config, frustum_depth(config))
    apex = (0.0, 0.0, 0.0)
    lines = [Line((*corners, corners[0]), FRUSTUM_RGBA)]
    lines += [Line((apex, corner), FRUSTUM_RGBA) for corner in corners]
    return Entity('camera_frustum', config.frame_id, tuple(lines))


class Marker(NamedTuple):
    """The detection in the image: centre (u, v) and radius, pixels (Foxglove's convention)."""

    u: float
    v: float
    radius: float


def detection_marker(model: CameraModel, x: float, y: float, z: float, theta: tuple[float, float]) -> Marker | None:
    """The ball centre the vision node estimated, (x, y, z) in the plate frame (z = h + r), at the
    plate angles `theta`, as a Marker; None when it is not finite or not in front of the camera.
    The radius is the ball's (z - h) at the centre's depth: f r / Z (its silhouette, to first
    order)."""
    if not all(math.isfinite(v) for v in (x, y, z, *theta)):
        return None
    R = plate_rotation_rows(*theta)
    world = tuple(R[i][0] * x + R[i][1] * y + R[i][2] * z for i in range(3))
    X, Y, Z = model.camera_point(*world)
    if not Z > 0.0:
        return None
    u, v = model.normalized_point_to_pixel(X / Z, Y / Z)
    radius = model.config.fx * (z - model.config.plate_surface_offset) / Z
    return Marker(u + FOXGLOVE_PIXEL_OFFSET, v + FOXGLOVE_PIXEL_OFFSET, radius)


# ----------------------------------------------------------------------------- Foxglove messages
def image_annotations(marker: Marker | None, stamp_ns: int):
    """A Marker as foxglove ImageAnnotations stamped `stamp_ns` (the frame's: the vision node
    stamps its estimate with it): a circle of the ball's radius and a point at its centre; none
    when there is no marker (a lost ball clears the drawing)."""
    from foxglove.messages import (
        CircleAnnotation,
        Color,
        ImageAnnotations,
        Point2,
        PointsAnnotation,
        PointsAnnotationType,
        Timestamp,
    )

    sec, nsec = divmod(max(int(stamp_ns), 0), 1_000_000_000)
    stamp = Timestamp(sec=sec, nsec=nsec)
    if marker is None:
        return ImageAnnotations()
    r, g, b, a = DETECTION_RGBA
    colour = Color(r=r, g=g, b=b, a=a)
    return ImageAnnotations(
        circles=[
            CircleAnnotation(
                timestamp=stamp,
                position=Point2(x=marker.u, y=marker.v),
                diameter=2.0 * marker.radius,
                thickness=2.0,
                fill_color=Color(r=r, g=g, b=b, a=0.0),
                outline_color=colour,
            )
        ],
        points=[
            PointsAnnotation(
                timestamp=stamp,
                type=PointsAnnotationType.Points,
                points=[Point2(x=marker.u, y=marker.v)],
                outline_color=colour,
                thickness=4.0,
            )
        ],
    )
