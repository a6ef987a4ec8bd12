"""The viewer's camera core (ballplate_bringup.viewer_camera): the camera's frame, its frustum and
the detection in the image, against numbers worked by hand for the nominal camera (320x240,
f = 320 px, c = (159.5, 119.5), 0.48 m above the pivot looking straight down: camera x = world x,
camera y = -world y, optical axis = -world z)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ballplate_bringup import viewer_camera as vc
from ballplate_bringup import viewer_scene as vs
from ballplate_common.camera_model import CameraConfig, CameraModel

NOMINAL = CameraConfig.looking_down()


def rotate(q, v):
    u, w = np.array(q[:3]), q[3]
    v = np.asarray(v, dtype=float)
    return v + 2 * w * np.cross(u, v) + 2 * np.cross(u, np.cross(u, v))


def test_the_nominal_camera_s_frame_by_hand():
    t = vc.camera_transform(NOMINAL)
    assert (t.parent, t.child) == ('world', 'camera_optical')
    assert t.translation == pytest.approx((0.0, 0.0, 0.48), abs=1e-12)
    # a half turn about x: q = +-(1, 0, 0, 0); camera x -> world x, camera y -> -world y, z -> -z
    assert abs(t.rotation[0]) == pytest.approx(1.0) and t.rotation[1:] == pytest.approx((0, 0, 0), abs=1e-12)
    assert rotate(t.rotation, (0, 1, 0)) == pytest.approx((0, -1, 0), abs=1e-12)
    assert rotate(t.rotation, (0, 0, 1)) == pytest.approx((0, 0, -1), abs=1e-12)


@pytest.mark.parametrize('rvec', [(math.pi, 0.0, 0.0), (2.9, 0.2, -0.1), (0.3, -0.5, 0.2), (0.0, 3.0, 0.5)])
def test_the_quaternion_is_the_camera_s_rotation(rvec):
    """rotation_quaternion(R_wc) rotates like R_wc = R_cw' for poses about any axis (each branch
    of Shepperd's method: trace > 0, and each diagonal the largest)."""
    config = NOMINAL.replace(rvec=rvec)
    q = vc.camera_transform(config).rotation
    assert sum(c * c for c in q) == pytest.approx(1.0) and q[3] >= 0.0
    for v in np.eye(3):
        assert rotate(q, v) == pytest.approx(config.R_cw.T @ v, abs=1e-12)
    for R in (np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])):
        q = vc.rotation_quaternion(R)
        for v in np.eye(3):
            assert rotate(q, v) == pytest.approx(R @ v, abs=1e-12)


def test_the_frustum_reaches_the_plate_by_hand():
    """Depth 0.48 m; the corners at pixel edges -0.5 and 319.5 / 239.5: x_n = (-0.5 - 159.5) / 320
    = -0.5 and +0.5, y_n = (-0.5 - 119.5) / 320 = -0.375 and +0.375, so at 0.48 m (+-0.24,
    +-0.18, 0.48): 0.48 x 0.36 m, the short side 1.2 x the 0.30 m plate (fov_margin)."""
    assert vc.frustum_depth(NOMINAL) == pytest.approx(0.48)
    corners = vc.image_corners(NOMINAL, 0.48)
    expected = [(-0.24, -0.18, 0.48), (0.24, -0.18, 0.48), (0.24, 0.18, 0.48), (-0.24, 0.18, 0.48)]
    for got, want in zip(corners, expected, strict=True):
        assert got == pytest.approx(want, abs=1e-12)
    entity = vc.frustum_entity(NOMINAL)
    assert entity.frame == 'camera_optical' and len(entity.primitives) == 5
    base, *edges = entity.primitives
    assert len(base.points) == 5 and base.points[0] == base.points[-1]
    assert all(edge.points[0] == (0.0, 0.0, 0.0) for edge in edges)
    # through the camera's transform the base lies on the level plate, z = 0 (as the test can fail:
    # a wrong sign of the rotation puts it at z = 0.96)
    t = vc.camera_transform(NOMINAL)
    for corner in corners:
        world = np.array(t.translation) + rotate(t.rotation, corner)
        assert world[2] == pytest.approx(0.0, abs=1e-12)
    # tilted 0.3 rad about x: the axis meets z = 0 at 0.48 / cos 0.3 along it
    tilted = NOMINAL.replace(rvec=(math.pi - 0.3, 0.0, 0.0))
    centre_z = float(tilted.centre_world[2])
    assert vc.frustum_depth(tilted) == pytest.approx(centre_z / math.cos(0.3))


def test_the_detection_by_hand():
    """Ball centre estimated at (0.1, 0.05) on a level plate, z = r = 0.013: camera point (0.1,
    -0.05, 0.467), so u = 320 * 0.1 / 0.467 + 159.5 = 228.0225, v = 320 * -0.05 / 0.467 + 119.5
    = 85.2388, and Foxglove's + 0.5; the radius 320 * 0.013 / 0.467 = 8.908 px."""
    model = CameraModel(NOMINAL)
    m = vc.detection_marker(model, 0.1, 0.05, 0.013, (0.0, 0.0))
    assert m is not None
    assert (m.u, m.v) == pytest.approx((228.0225 + 0.5, 85.2388 + 0.5), abs=1e-3)
    assert m.radius == pytest.approx(8.908, abs=1e-3)
    # the centre of a level plate: the image centre, (160, 120) in Foxglove's pixels
    m0 = vc.detection_marker(model, 0.0, 0.0, 0.013, (0.0, 0.0))
    assert (m0.u, m0.v) == pytest.approx((160.0, 120.0), abs=1e-9)
    # tilted by theta_x = 0.1 (eq. 2: world = Rx(0.1) [0, 0, r]): (0, -r sin 0.1, r cos 0.1)
    # -> camera (0, r sin 0.1, 0.48 - r cos 0.1), v = 320 r sin 0.1 / (0.48 - r cos 0.1) + 119.5
    r = 0.013
    mt = vc.detection_marker(model, 0.0, 0.0, r, (0.1, 0.0))
    want_v = 320 * r * math.sin(0.1) / (0.48 - r * math.cos(0.1)) + 119.5 + 0.5
    assert (mt.u, mt.v) == pytest.approx((160.0, want_v), abs=1e-9)
    assert vc.detection_marker(model, math.nan, 0.0, r, (0.0, 0.0)) is None
    assert vc.detection_marker(model, 0.0, 0.0, 0.6, (0.0, 0.0)) is None  # behind the camera


def test_the_detection_uses_the_lens_distortion():
    model = CameraModel(NOMINAL.replace(distortion=(-0.2, 0.05, 0.0, 0.0, 0.0)))
    m = vc.detection_marker(model, 0.1, 0.05, 0.013, (0.0, 0.0))
    u, v = model.project(np.array([[0.1, 0.05, 0.013]]))[0]  # OpenCV's projection of the same point
    assert (m.u, m.v) == pytest.approx((u + 0.5, v + 0.5), abs=1e-6)


def test_the_foxglove_messages():
    m = vc.Marker(228.5, 85.7, 8.9)
    ann = vc.image_annotations(m, 1_500_000_123)
    assert len(ann.encode()) > 20
    text = repr(ann)
    assert 'diameter: 17.8' in text and 'x: 228.5' in text and 'nsec: 500000123' in text
    assert repr(vc.image_annotations(None, 0)).count('circles') <= 1 and 'diameter' not in repr(
        vc.image_annotations(None, 0)
    )


def test_the_scene_and_tree_carry_the_camera_while_it_runs():
    state = vs.SceneState()
    assert 'camera_frustum' not in [e.id for e in vs.scene_entities(state)]
    state.camera = (vc.frustum_entity(NOMINAL), vc.camera_transform(NOMINAL))
    assert [e.id for e in vs.scene_entities(state)][-1] == 'camera_frustum'
    assert ('world', 'camera_optical') in [(t.parent, t.child) for t in vs.transforms(state)]
    assert 'camera_frustum' in repr(vs.scene_update(state)) and 'camera_optical' in repr(vs.frame_transforms(state))
