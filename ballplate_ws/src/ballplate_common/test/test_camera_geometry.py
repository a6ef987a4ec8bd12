"""Eq. 2, the ray-plane back-projection and the sphere centroid correction, checked independently."""

import math

import numpy as np
import pytest

from ballplate_common.camera_geometry import (
    ball_centre_world,
    correct_sphere_centroid,
    intersect_ball_plane,
    plate_rotation,
    plate_rotation_rate,
    sphere_silhouette_offset,
)
from ballplate_common.camera_model import CameraConfig, CameraModel


def rx(a):
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def ry(a):
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


@pytest.mark.parametrize('tx,ty', [(0.1, -0.2), (-0.3, 0.05), (0.0, 0.7)])
def test_eq2_is_rx_times_ry(tx, ty):
    R = plate_rotation(tx, ty)
    assert np.allclose(R, rx(tx) @ ry(ty))
    # entries as printed in eq. 2
    sx, cx, sy, cy = math.sin(tx), math.cos(tx), math.sin(ty), math.cos(ty)
    assert R[1, 0] == pytest.approx(sx * sy) and R[2, 0] == pytest.approx(-cx * sy)
    assert R[1, 2] == pytest.approx(-sx * cy) and R[2, 1] == pytest.approx(sx)


def test_rotation_rate_is_the_derivative():
    tx, ty, wx, wy, h = 0.2, -0.1, 0.7, -1.3, 1e-6
    fd = (plate_rotation(tx + wx * h, ty + wy * h) - plate_rotation(tx - wx * h, ty - wy * h)) / (2 * h)
    assert np.allclose(plate_rotation_rate(tx, ty, wx, wy), fd, atol=1e-8)


def test_positive_theta_y_lowers_plus_x_and_positive_theta_x_raises_plus_y():
    # the sign conventions of paper-notes.md: ball rolls to +x for theta_y > 0, to -y for theta_x > 0
    assert ball_centre_world(0.1, 0, 0, 0.1, 0.0)[2] < 0
    assert ball_centre_world(0, 0.1, 0.1, 0, 0.0)[2] > 0


@pytest.mark.parametrize('dist', [(0, 0, 0, 0, 0), (-0.25, 0.08, 0.001, -0.002, 0.01)])
def test_back_projection_inverts_projection(dist):
    model = CameraModel(CameraConfig.looking_down(distortion=dist, plate_surface_offset=0.02))
    rng = np.random.default_rng(3)
    for _ in range(20):
        x, y = rng.uniform(-0.14, 0.14, 2)
        tx, ty = rng.uniform(-0.15, 0.15, 2)
        c = ball_centre_world(x, y, tx, ty, 0.013, 0.02)
        px = model.project(c)
        ray = model.rays_world(model.undistort_normalized(px))[0]
        p = intersect_ball_plane(model.centre, ray, tx, ty, 0.013, 0.02)
        assert p == pytest.approx([x, y, 0.033], abs=1e-9)


def test_silhouette_offset_against_a_sampled_cone():
    # sample the tangent cone of the sphere, project its rays onto z = 1, take the polygon centroid
    alpha, beta = 0.4, 0.05
    axis = np.array([math.sin(alpha), 0, math.cos(alpha)])
    e1, e2 = np.array([math.cos(alpha), 0, -math.sin(alpha)]), np.array([0.0, 1, 0])
    phi = np.linspace(0, 2 * np.pi, 4001)
    d = math.cos(beta) * axis[:, None] + math.sin(beta) * (np.cos(phi) * e1[:, None] + np.sin(phi) * e2[:, None])
    x, y = d[0] / d[2], d[1] / d[2]
    cross = x[:-1] * y[1:] - x[1:] * y[:-1]
    cx = np.sum((x[:-1] + x[1:]) * cross) / (3 * np.sum(cross))
    assert sphere_silhouette_offset(alpha, beta) == pytest.approx(cx, abs=1e-9)
    assert sphere_silhouette_offset(alpha, beta) - math.tan(alpha) > 4e-4


def test_centroid_correction_inverts_the_offset():
    distance, r = 0.47, 0.013
    beta = math.asin(r / distance)
    for alpha, phi in ((0.3, 0.4), (0.05, -2.0), (0.0, 0.0)):
        true_xn = math.tan(alpha) * np.array([math.cos(phi), math.sin(phi)])
        measured = sphere_silhouette_offset(alpha, beta) * np.array([math.cos(phi), math.sin(phi)])
        assert correct_sphere_centroid(measured, distance, r) == pytest.approx(true_xn, abs=1e-12)


def test_parallel_ray_is_an_error():
    with pytest.raises(ValueError, match='parallel'):
        intersect_ball_plane(np.array([0, 0, 0.48]), np.array([1.0, 0, 0]), 0, 0, 0.013)


@pytest.mark.parametrize('dist', [(0, 0, 0, 0, 0), (-0.25, 0.08, 0.001, -0.002, 0.01)])
def test_single_point_float_paths_match_opencv(dist):
    # the tracker's per-frame float arithmetic against cv2.projectPoints / cv2.undistortPoints
    model = CameraModel(CameraConfig.looking_down(distortion=dist, rvec=(3.1, 0.05, -0.04)))
    rng = np.random.default_rng(5)
    for _ in range(50):
        p = np.append(rng.uniform(-0.16, 0.16, 2), rng.uniform(-0.03, 0.05))
        assert model.project_point(*p) == pytest.approx(model.project(p)[0], abs=1e-9)
        assert model.camera_point(*p) == pytest.approx(model.world_to_camera(p)[0], abs=1e-15)
        u, v = rng.uniform(0, 320), rng.uniform(0, 240)
        assert model.undistort_point(u, v) == pytest.approx(model.undistort_normalized([[u, v]])[0], abs=1e-12)
    with pytest.raises(ValueError, match='finite'):
        model.undistort_point(math.nan, 3.0)
