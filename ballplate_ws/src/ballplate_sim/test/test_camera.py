"""Virtual camera against hand-computed projections, the exact sphere silhouette and blur extents."""

import math

import cv2
import numpy as np
import pytest

from ballplate_common.camera_geometry import ball_centre_world, sphere_silhouette_offset
from ballplate_common.camera_model import CameraConfig
from ballplate_sim.camera import Distractor, RenderConfig, VirtualCamera, _ball_kernel_numba

R_BALL = 0.013
FLAT = dict(ambient=1.0, diffuse=0.0, specular=0.0, noise_sigma=0.0, clutter=False)


def alpha_map(cam, q, qd=None):
    """Per-pixel ball coverage, from a uniformly coloured ball rendered noiselessly."""
    with_ball = cam.render(q, qd, rng=0).astype(float)
    without = cam.render(q, qd, rng=0, ball_visible=False).astype(float)
    ball = np.asarray(cam.config.ball_bgr, float)
    # per pixel: frame = bg (1 - a) + ball a, solved in the channel with the largest contrast
    ch = int(np.argmax(np.abs(ball - without[120, 160])))
    return np.clip((with_ball[..., ch] - without[..., ch]) / (ball[ch] - without[..., ch]), 0, 1)


def centroid(alpha):
    v, u = np.mgrid[0 : alpha.shape[0], 0 : alpha.shape[1]]
    return np.array([(alpha * u).sum(), (alpha * v).sum()]) / alpha.sum()


def test_default_pose_and_hand_projection():
    cam = VirtualCamera()
    info = cam.camera_info()
    assert (info['width'], info['height']) == (320, 240)
    assert info['K'] == pytest.approx([320.0, 0, 159.5, 0, 320.0, 119.5, 0, 0, 1])
    assert len(info['P']) == 12 and len(info['R']) == 9 and info['frame_id']
    # level plate, ball at x = 0.06: centre (0.06, 0, r), 0.48 - r below the camera
    u, v = cam.ball_centre_pixel([0.06, 0.0, 0.0, 0.0])
    assert u == pytest.approx(159.5 + 320 * 0.06 / (0.48 - R_BALL))
    assert v == pytest.approx(119.5)
    # +y is image up
    u, v = cam.ball_centre_pixel([0.0, 0.05, 0.0, 0.0])
    assert v == pytest.approx(119.5 - 320 * 0.05 / (0.48 - R_BALL))
    # the plate (0.30 m) fits in the 240 px side: f = 120 * 0.48 / 0.18
    half = cam.model.project(np.array([[0.15, 0.15, 0.0], [-0.15, -0.15, 0.0]]))
    assert np.all((half >= 0) & (half < [320, 240]))


def test_tilt_moves_the_ball_as_eq2_says():
    cam = VirtualCamera()
    # theta_y > 0: R e_x = (cos, 0, -sin): the +x end of the plate goes down (away from camera)
    theta = 0.1
    u, v = cam.ball_centre_pixel([0.1, 0.0, 0.0, theta])
    X = 0.1 * math.cos(theta) + R_BALL * math.sin(theta)
    Z = -0.1 * math.sin(theta) + R_BALL * math.cos(theta)
    assert u == pytest.approx(159.5 + 320 * X / (0.48 - Z))
    assert v == pytest.approx(119.5)


def test_sphere_silhouette_centroid_is_the_ellipse_centre_not_the_projected_centre():
    cam = VirtualCamera(render=RenderConfig(**FLAT))
    q = [0.13, 0.10, 0.0, 0.0]
    a = alpha_map(cam, q)
    c = np.array([0.13, 0.10, R_BALL])
    D = np.linalg.norm(c - [0, 0, 0.48])
    xn = np.array([c[0], -c[1]]) / (0.48 - c[2])
    rho = np.linalg.norm(xn)
    beta = math.asin(R_BALL / D)
    ellipse_centre = xn / rho * sphere_silhouette_offset(math.atan(rho), beta)
    expected = 320 * ellipse_centre + [159.5, 119.5]
    projected = cam.ball_centre_pixel(q)
    assert np.linalg.norm(expected - projected) > 0.08  # the effect is there (~0.1 px here)
    assert np.linalg.norm(centroid(a) - expected) < 0.02
    # area: the ellipse's pi a b with a = (tan(al+be) - tan(al-be))/2, b = tan(be) / cos(al) (in f units)
    al = math.atan(rho)
    semi_a = (math.tan(al + beta) - math.tan(al - beta)) / 2 * 320
    semi_b = 320 * math.sin(beta) / math.sqrt(math.cos(al) ** 2 - math.sin(beta) ** 2)
    assert a.sum() == pytest.approx(math.pi * semi_a * semi_b, rel=0.01)


def test_exposure_blur_spreads_the_ball_along_its_motion_symmetrically():
    cfg = RenderConfig(exposure_s=0.008, blur_substeps=9, **FLAT)
    cam = VirtualCamera(render=cfg)
    q, qd = [0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]  # 1 m/s along x: 8 mm in the exposure
    a_still = alpha_map(cam, q)
    a_blur = alpha_map(cam, q, qd)
    smear_px = 1.0 * 0.008 * 320 / (0.48 - R_BALL)  # ~5.5 px

    def width(a):  # columns the ball touches
        return (a.sum(axis=0) > 0.5).sum()

    def height(a):
        return (a.sum(axis=1) > 0.5).sum()

    assert width(a_blur) - width(a_still) == pytest.approx(smear_px, abs=1.5)
    assert height(a_blur) == pytest.approx(height(a_still), abs=1)
    assert a_blur.sum() == pytest.approx(a_still.sum(), rel=0.01)  # coverage is conserved
    assert np.linalg.norm(centroid(a_blur) - centroid(a_still)) < 0.03  # mid-exposure position


def test_plate_rates_blur_the_ball_too():
    cam = VirtualCamera(render=RenderConfig(exposure_s=0.008, blur_substeps=9, **FLAT))
    q = [0.1, 0.0, 0.0, 0.0]
    # theta_y rate 20 rad/s: over 8 ms the x = 0.1 m point moves +-8 mm along z, the ball's
    # image scales by +-1.7 %: its far side (u ~ 230 px) smears by ~ +-0.7 px
    a_blur = alpha_map(cam, q, [0.0, 0.0, 0.0, 20.0])
    a_still = alpha_map(cam, q)
    assert np.abs(a_blur - a_still).max() > 0.1
    assert a_blur.sum() == pytest.approx(a_still.sum(), rel=0.01)


def test_noise_level_and_seeding():
    cam = VirtualCamera(render=RenderConfig(noise_sigma=3.0, clutter=False))
    clean = VirtualCamera(render=RenderConfig(noise_sigma=0.0, clutter=False))
    q = [0.02, 0.03, 0.01, -0.02]
    a, b, c = cam.render(q, rng=1), cam.render(q, rng=1), cam.render(q, rng=2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    residual = a.astype(float) - clean.render(q, rng=1)
    assert residual.std() == pytest.approx(3.0, rel=0.1)
    assert abs(residual.mean()) < 0.2


def test_lens_distortion_uses_the_opencv_model():
    config = CameraConfig.looking_down(distortion=(-0.25, 0.08, 0.001, -0.002, 0.0))
    cam = VirtualCamera(config, RenderConfig(**FLAT))
    q = [0.11, -0.09, 0.02, 0.03]
    # the ball's centre, projected by OpenCV from camera coordinates
    c = cam.model.world_to_camera(ball_centre_world(*q, R_BALL))
    expected, _ = cv2.projectPoints(c.reshape(1, 1, 3), np.zeros(3), np.zeros(3), config.K, config.D)
    assert np.allclose(cam.ball_centre_pixel(q), expected.reshape(2), atol=1e-6)
    undistorted = VirtualCamera(render=RenderConfig(**FLAT)).ball_centre_pixel(q)
    assert np.linalg.norm(expected.reshape(2) - undistorted) > 1.5  # distortion matters here
    assert np.linalg.norm(centroid(alpha_map(cam, q)) - expected.reshape(2)) < 0.3


def test_background_is_cached_until_the_plate_moves():
    cam = VirtualCamera()
    cam.render([0, 0, 0.0, 0.0])
    cam.render([0.05, 0, 0.0, 0.0])
    assert cam.background_renders == 1
    cam.render([0.05, 0, 0.02, 0.0])
    assert cam.background_renders == 2


def test_numba_and_numpy_ball_kernels_agree():
    if _ball_kernel_numba is None:
        pytest.skip('numba unavailable')
    cam = VirtualCamera(render=RenderConfig(noise_sigma=0.0))
    q, qd = [0.07, -0.03, 0.05, -0.04], [0.3, 0.2, 0.5, -0.4]
    a = cam.render(q, qd, rng=0)
    cam.use_numba = False
    b = cam.render(q, qd, rng=0)
    assert np.abs(a.astype(int) - b).max() <= 1
    assert np.abs(a.astype(int) - cam.render(q, qd, rng=0, ball_visible=False)).max() > 100


def test_distractor_and_occluder_are_drawn():
    cam = VirtualCamera(
        render=RenderConfig(distractors=(Distractor(centre_px=(20, 20), radius_px=8),), noise_sigma=0.0)
    )
    img = cam.render([0, 0, 0, 0])
    assert np.abs(img[20, 20].astype(int) - cam.config.ball_bgr).max() < 3
    u, v = cam.ball_centre_pixel([0, 0, 0, 0])
    box = np.array([[u - 15, v - 15], [u + 15, v - 15], [u + 15, v + 15], [u - 15, v + 15]])
    occluded = cam.render([0, 0, 0, 0], occluders=[box])
    assert np.abs(occluded[int(v), int(u)].astype(int) - cam.config.ball_bgr).max() > 100


@pytest.mark.parametrize('bad', [[0, 0, 0], [0, 0, float('nan'), 0], [[0, 0], [0, 0]]])
def test_bad_state_is_a_clear_error(bad):
    with pytest.raises(ValueError, match='q must'):
        VirtualCamera().render(bad)


def test_bad_configuration_is_a_clear_error():
    with pytest.raises(ValueError, match='exposure'):
        VirtualCamera(render=RenderConfig(exposure_s=0.01))
    with pytest.raises(ValueError):
        RenderConfig(noise_sigma=-1.0)
    with pytest.raises(ValueError, match='distortion'):
        CameraConfig(distortion=(0.1, 0.2))
