"""Plate geometry: eq. 2 of the paper, ball centre in the world, pixel ray -> plate frame.

The plate frame is the world frame rotated by R_1^0 = Rx(theta_x) Ry(theta_y) (eq. 2, as printed),
with its origin at the pivot. The plate surface lies at z_p = h (``surface_offset``, default 0) and
the ball centre at p_b^1 = [x, y, h + r] (eq. 6 with h = 0); in the world p_b^0 = R_1^0 p_b^1.
"""

from __future__ import annotations

import math

import numpy as np


def plate_rotation(theta_x: float, theta_y: float) -> np.ndarray:
    """R_1^0 of eq. 2: plate -> world rotation, Rx(theta_x) @ Ry(theta_y)."""
    return np.array(plate_rotation_rows(theta_x, theta_y))


def plate_rotation_rows(theta_x: float, theta_y: float) -> tuple[tuple[float, float, float], ...]:
    """``plate_rotation`` as rows of floats (for per-point arithmetic without numpy's call cost)."""
    sx, cx = math.sin(theta_x), math.cos(theta_x)
    sy, cy = math.sin(theta_y), math.cos(theta_y)
    return ((cy, 0.0, sy), (sx * sy, cx, -sx * cy), (-cx * sy, sx, cx * cy))


def plate_rotation_rate(theta_x: float, theta_y: float, rate_x: float, rate_y: float) -> np.ndarray:
    """d/dt R_1^0 for plate rates (rate_x, rate_y) (analytic derivative of eq. 2)."""
    sx, cx = math.sin(theta_x), math.cos(theta_x)
    sy, cy = math.sin(theta_y), math.cos(theta_y)
    dRx = np.array([[0.0, 0.0, 0.0], [cx * sy, -sx, -cx * cy], [sx * sy, cx, -sx * cy]])
    dRy = np.array([[-sy, 0.0, cy], [sx * cy, 0.0, sx * sy], [-cx * cy, 0.0, -cx * sy]])
    return rate_x * dRx + rate_y * dRy


def ball_centre_world(
    x: float, y: float, theta_x: float, theta_y: float, radius: float, surface_offset: float = 0.0
) -> np.ndarray:
    """p_b^0 = R_1^0 [x, y, h + r] (eqs. 2, 6)."""
    return plate_rotation(theta_x, theta_y) @ np.array([x, y, surface_offset + radius])


class PlatePlane:
    """The tilted plate for one frame, in floats: R_1^0 of eq. 2 and the plane n . p = h + r of
    the ball centre (n = R_1^0 e_z), seen from the camera centre o (world -> camera rotation
    R_cw as rows). The tracker maps a few rays per frame through it, the virtual camera a few
    ball positions."""

    __slots__ = ('R', 'normal', 'origin', 'height', 'ball_height', '_rays')

    def __init__(
        self,
        camera_centre: tuple[float, float, float],
        R_cw_rows: tuple,
        theta_x: float,
        theta_y: float,
        surface_offset: float,
        radius: float,
    ) -> None:
        self.R = R = plate_rotation_rows(theta_x, theta_y)
        self.normal = n = (R[0][2], R[1][2], R[2][2])
        self.origin = o = camera_centre
        self.ball_height = surface_offset + radius
        self.height = self.ball_height - (n[0] * o[0] + n[1] * o[1] + n[2] * o[2])
        self._rays = R_cw_rows  # world ray = R_cw' [xn, yn, 1]

    def centre_world(self, x: float, y: float) -> tuple[float, float, float]:
        """p_b^0 = R_1^0 [x, y, h + r] (eqs. 2, 6)."""
        R, z = self.R, self.ball_height
        return (
            R[0][0] * x + R[0][1] * y + R[0][2] * z,
            R[1][0] * x + R[1][1] * y + R[1][2] * z,
            R[2][0] * x + R[2][1] * y + R[2][2] * z,
        )

    def intersect(self, xn: float, yn: float) -> tuple[tuple[float, float, float], float, tuple]:
        """(world point, ray parameter s, ray d) where the ray through normalized (xn, yn) meets
        the ball-centre plane: p = o + s d."""
        r0, r1, r2 = self._rays
        d = (r0[0] * xn + r1[0] * yn + r2[0], r0[1] * xn + r1[1] * yn + r2[1], r0[2] * xn + r1[2] * yn + r2[2])
        n, o = self.normal, self.origin
        denom = n[0] * d[0] + n[1] * d[1] + n[2] * d[2]
        s = self.height / denom if denom != 0.0 else -1.0
        if not s > 0:
            raise ValueError('the ray misses the plate plane')
        return (o[0] + s * d[0], o[1] + s * d[1], o[2] + s * d[2]), s, d

    def to_plate(self, p: tuple[float, float, float]) -> tuple[float, float]:
        """[x, y] of (R_1^0)' p: a world vector in the plate frame."""
        R = self.R
        return (R[0][0] * p[0] + R[1][0] * p[1] + R[2][0] * p[2], R[0][1] * p[0] + R[1][1] * p[1] + R[2][1] * p[2])


def intersect_ball_plane(
    origin: np.ndarray,
    direction: np.ndarray,
    theta_x: float,
    theta_y: float,
    radius: float,
    surface_offset: float = 0.0,
) -> np.ndarray:
    """Ball centre in the plate frame from a ray through it (world frame).

    The ball centre lies on the plane z_p = h + r of the tilted plate, i.e. n . p = h + r with
    n = R_1^0 e_z. Returns [x, y, h + r] in the plate frame; raises if the ray is parallel to the
    plate or meets it behind the camera.
    """
    R = plate_rotation(theta_x, theta_y)
    normal = R[:, 2]
    denom = float(normal @ direction)
    if abs(denom) < 1e-9:
        raise ValueError('ray is parallel to the plate')
    s = (surface_offset + radius - float(normal @ origin)) / denom
    if s <= 0.0:
        raise ValueError('plate plane is behind the camera')
    return R.T @ (origin + s * direction)


def sphere_silhouette_offset(alpha: float, beta: float) -> float:
    """Radial position (normalized image units) of the centroid of a sphere's image.

    A sphere seen under half-angle beta = asin(r/D), its centre at angle alpha off the optical
    axis, images as an ellipse whose radial extremes are tan(alpha -+ beta); its centroid (the
    ellipse centre) is at [tan(alpha+beta) + tan(alpha-beta)]/2 = sin 2a / (cos 2a + cos 2b), a
    little outward of the projected centre tan(alpha).
    """
    return math.sin(2 * alpha) / (math.cos(2 * alpha) + math.cos(2 * beta))


def correct_sphere_centroid(normalized: np.ndarray, distance: float, radius: float) -> np.ndarray:
    """Ideal normalized coordinates of the sphere centre's projection from its image centroid.

    Inverts ``sphere_silhouette_offset`` along the radial direction (Newton, 3 steps) for a
    sphere at ``distance`` from the camera centre.
    """
    m = np.asarray(normalized, dtype=float).reshape(2)
    return m * sphere_centroid_scale(float(np.hypot(m[0], m[1])), distance, radius)


def sphere_centroid_scale(rho: float, distance: float, radius: float) -> float:
    """The factor taking an image centroid at radius ``rho`` (normalized) to the projection of the
    sphere centre (``correct_sphere_centroid`` in floats, for one point)."""
    if rho < 1e-12 or distance <= radius:
        return 1.0
    beta = math.asin(radius / distance)
    alpha = math.atan(rho)
    c2b = math.cos(2 * beta)
    for _ in range(3):
        c2a, s2a = math.cos(2 * alpha), math.sin(2 * alpha)
        den = c2a + c2b
        # d/da sin2a/(cos2a + cos2b) = 2 (1 + cos2a cos2b) / (cos2a + cos2b)^2
        alpha -= (s2a / den - rho) / (2.0 * (1.0 + c2a * c2b) / (den * den))
    return math.tan(alpha) / rho
