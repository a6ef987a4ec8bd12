"""The camera path end to end on frames from the virtual camera, against the rendered ground truth."""

import math

import cv2
import numpy as np
import pytest

from ballplate_common.camera_model import CameraConfig
from ballplate_sim.camera import Distractor, RenderConfig, VirtualCamera
from ballplate_vision.detection import BallDetector, ImageFormatError, decode_image
from ballplate_vision.tracker import BallTracker, TrackerConfig, TrackStatus

RATE = 120.0
OMEGA, RADIUS, TILT = 6.0, 0.06, math.radians(4.0)


def circle(t):
    """The paper's 6 rad/s, R = 0.06 m circle; the plate tilts +-4 deg along with it."""
    c, s = math.cos(OMEGA * t), math.sin(OMEGA * t)
    q = np.array([RADIUS * c, RADIUS * s, -TILT * s, TILT * c])
    qd = np.array([-RADIUS * OMEGA * s, RADIUS * OMEGA * c, -TILT * OMEGA * c, -TILT * OMEGA * s])
    return q, qd


def run(cam, motion, frames, tracker=None, seed=5, per_frame=None):
    """Render ``frames`` frames of ``motion(t) -> (q, qd)`` and track them; per_frame(k) gives
    extra render arguments (occlusion)."""
    tracker = tracker or BallTracker(cam.camera)
    rng = np.random.default_rng(seed)
    out = []
    for k in range(frames):
        t = k / RATE
        q, qd = motion(t)
        kwargs = per_frame(k) if per_frame else {}
        res = tracker.process(cam.render(q, qd, rng, **kwargs), t, q[2], q[3])
        out.append((k, q, qd, res))
    return tracker, out


def errors(out, settle=24):
    pos = np.array([r.position - q[:2] for k, q, qd, r in out if k >= settle and r.position is not None])
    vel = np.array([r.velocity - qd[:2] for k, q, qd, r in out if k >= settle and r.position is not None])

    def rms(e):
        return float(np.sqrt((e**2).sum(axis=1).mean()))

    return rms(pos), rms(vel), len(pos)


@pytest.fixture(scope='module')
def cam():
    return VirtualCamera()


def test_ball_at_rest_tilted_plate(cam):
    q = np.array([0.08, -0.06, 0.03, -0.05])
    _, out = run(cam, lambda t: (q, np.zeros(4)), 120)
    pos_rms, vel_rms, n = errors(out)
    assert n == 96 and all(r.status is TrackStatus.TRACKING for *_, r in out)
    assert pos_rms <= 0.5e-3
    assert vel_rms <= 0.015  # m/s, the filter noise at rest (measured ~5 mm/s)
    cov = out[-1][3].position_covariance
    assert 0 < cov[0, 0] < (0.5e-3) ** 2 and np.allclose(cov, cov.T)


def test_circle_6_rad_s(cam):
    _, out = run(cam, circle, 240)
    pos_rms, vel_rms, n = errors(out)
    assert n == 216
    assert pos_rms <= 1.5e-3  # measured 0.15 mm
    assert vel_rms <= 0.025  # m/s, of 0.36 m/s (measured 10 mm/s)


def test_tracker_searches_a_roi_while_tracking_and_full_frame_when_lost(cam):
    _, out = run(cam, circle, 10)
    assert out[0][3].roi is None and out[5][3].roi is not None
    u0, v0, u1, v1 = out[5][3].roi
    assert (u1 - u0) * (v1 - v0) < 0.1 * 320 * 240


def test_occlusion_coasts_then_loses_then_reacquires(cam):
    hidden = range(60, 90)  # 30 frames = 0.25 s > lost_timeout (0.1 s)

    def per_frame(k):
        return {'ball_visible': k not in hidden}

    _, out = run(cam, circle, 150, per_frame=per_frame)
    status = [r.status for *_, r in out]
    assert status[60] is TrackStatus.COASTING and status[61] is TrackStatus.COASTING
    timeout_frames = int(TrackerConfig().lost_timeout * RATE)
    assert all(s is TrackStatus.LOST for s in status[60 + timeout_frames + 1 : 90])
    assert all(r.position is None for *_, r in out[60 + timeout_frames + 1 : 90])
    assert status[90] is TrackStatus.TRACKING and out[90][3].roi is None  # full-frame search
    pos_rms, _, _ = errors([o for o in out if o[0] >= 110])
    assert pos_rms <= 1.5e-3


def test_coasting_prediction_stays_close_for_a_few_frames(cam):
    hidden = range(60, 64)
    _, out = run(cam, circle, 64, per_frame=lambda k: {'ball_visible': k not in hidden})
    k, q, qd, r = out[63]
    assert r.status is TrackStatus.COASTING
    assert np.linalg.norm(r.position - q[:2]) < 3e-3  # 4 frames of CA prediction on the circle


def test_ball_leaving_the_view_is_lost_and_found_again(cam):
    def motion(t):
        x = 0.05 if t < 0.3 or t >= 0.6 else 0.45  # 0.45 m: outside the image
        return np.array([x, 0.02, 0.0, 0.0]), np.zeros(4)

    _, out = run(cam, motion, 100)
    status = [r.status for *_, r in out]
    assert status[40] is TrackStatus.COASTING and status[60] is TrackStatus.LOST
    assert status[75] is TrackStatus.TRACKING
    assert np.linalg.norm(out[-1][3].position - [0.05, 0.02]) < 0.5e-3


def test_ball_coloured_distractor_off_the_plate_is_ignored():
    cam = VirtualCamera(
        render=RenderConfig(
            distractors=(
                Distractor(centre_px=(25.0, 30.0), radius_px=9.0),
                Distractor(centre_px=(295.0, 200.0), radius_px=9.0),
            )
        )
    )
    q = np.array([-0.05, 0.04, 0.0, 0.02])
    tracker = BallTracker(cam.camera)
    res = tracker.process(cam.render(q, rng=1), 0.0, q[2], q[3])
    assert res.candidates >= 3  # the look-alikes were seen as blobs ...
    assert np.linalg.norm(res.position - q[:2]) < 0.5e-3  # ... and rejected: off the plate
    # with the ball hidden the tracker does not lock onto them
    tracker.reset()
    assert tracker.process(cam.render(q, rng=1, ball_visible=False), 0.1, 0, 0).status is TrackStatus.LOST


def test_detector_rejects_wrong_size_and_shape():
    img = np.full((240, 320, 3), 60, np.uint8)
    orange = (30, 110, 235)
    cv2.circle(img, (50, 50), 25, orange, -1)  # too big (r = 25 px, ball ~9 px)
    cv2.circle(img, (250, 60), 3, orange, -1)  # too small
    cv2.rectangle(img, (100, 180), (150, 186), orange, -1)  # a bar: wrong shape
    cv2.circle(img, (200, 150), 9, orange, -1)  # the ball
    blobs = BallDetector().detect(img, 9.0)
    assert len(blobs) == 1 and (blobs[0].u, blobs[0].v) == pytest.approx((200, 150), abs=0.05)


def test_perspective_centroid_correction_matters_at_the_plate_corner():
    # The sphere's image centroid sits ~0.09 px (0.13 mm) outward of its projected centre at the
    # corner. A single binary centroid has ~0.05 px quantisation error, so average over a 5x5 grid
    # of sub-pixel positions: the quantisation averages out, the systematic offset does not.
    cam = VirtualCamera(render=RenderConfig(noise_sigma=0.0, ambient=1.0, diffuse=0.0, specular=0.0))
    plain, fixed = BallTracker(cam.camera, TrackerConfig(sphere_correction=False)), BallTracker(cam.camera)
    err_plain, err_fixed = [], []
    for dx in np.linspace(0, 1.2e-3, 5):
        for dy in np.linspace(0, 1.2e-3, 5):
            q = np.array([0.125 + dx, 0.115 + dy, 0.0, 0.0])
            img = cam.render(q)
            plain.reset(), fixed.reset()
            err_plain.append(plain.process(img, 0, 0, 0).measurement - q[:2])
            err_fixed.append(fixed.process(img, 0, 0, 0).measurement - q[:2])
    bias_plain = np.linalg.norm(np.mean(err_plain, axis=0))
    bias_fixed = np.linalg.norm(np.mean(err_fixed, axis=0))
    assert bias_plain > 0.1e-3 and bias_fixed < 0.03e-3


def test_distorted_camera(cam):
    config = CameraConfig.looking_down(distortion=(-0.2, 0.05, 0.0, 0.0, 0.0))
    dcam = VirtualCamera(config)
    _, out = run(dcam, circle, 120)
    pos_rms, _, _ = errors(out)
    assert pos_rms <= 1.5e-3


@pytest.mark.parametrize(
    'image,match',
    [
        (np.zeros((480, 640, 3), np.uint8), '640x480'),
        (np.zeros((240, 320), np.uint8), '3-channel'),
        (np.zeros((240, 320, 3), np.float32), 'uint8'),
        ([[0]], 'numpy array'),
    ],
)
def test_bad_images_are_a_clear_error(image, match):
    with pytest.raises(ImageFormatError, match=match):
        BallTracker().process(image, 0.0, 0.0, 0.0)


def test_nan_angles_and_backwards_time_are_errors(cam):
    tracker = BallTracker(cam.camera)
    img = cam.render([0, 0, 0, 0])
    with pytest.raises(ValueError, match='theta_x'):
        tracker.process(img, 0.0, math.nan, 0.0)
    tracker.process(img, 1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match='older'):
        tracker.process(img, 0.5, 0.0, 0.0)


def test_decode_image_handles_padding_rgb_and_refuses_mono():
    img = np.random.default_rng(0).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    padded = np.zeros((240, 320 * 3 + 8), np.uint8)
    padded[:, :960] = img.reshape(240, 960)
    assert np.array_equal(decode_image('bgr8', 240, 320, 968, padded.tobytes(), 320, 240), img)
    rgb = img[:, :, ::-1].copy()
    assert np.array_equal(decode_image('rgb8', 240, 320, 960, rgb.tobytes(), 320, 240), img)
    with pytest.raises(ImageFormatError, match='mono8'):
        decode_image('mono8', 240, 320, 320, bytes(320 * 240), 320, 240)
    with pytest.raises(ImageFormatError, match='640x480'):
        decode_image('bgr8', 480, 640, 1920, bytes(1920 * 480), 320, 240)
    with pytest.raises(ImageFormatError, match='too short'):
        decode_image('bgr8', 240, 320, 960, bytes(100), 320, 240)


def test_sudden_acceleration_is_followed_not_gated_out(cam):
    # at rest, then the plate snaps to 12 deg at t = 0.2 s: a = 5/7 g sin(12 deg) = 1.46 m/s^2 from
    # standstill (an acceleration step, i.e. a jerk impulse the filter's model does not expect)
    a, t0 = 5 / 7 * 9.81 * math.sin(math.radians(12)), 0.2

    def motion(t):
        tau = max(0.0, t - t0)
        theta = math.radians(12) if t >= t0 else 0.0
        return np.array([-0.05 + 0.5 * a * tau**2, 0.0, 0.0, theta]), np.array([a * tau, 0.0, 0.0, 0.0])

    _, out = run(cam, motion, 60)
    assert not any(r.rejected for *_, r in out)
    assert all(r.status is TrackStatus.TRACKING for *_, r in out)
    worst = max(np.linalg.norm(r.position - q[:2]) for k, q, qd, r in out if k >= 24)
    assert worst < 1.5e-3


@pytest.mark.parametrize('tx,ty', [(0.0, 0.0), (0.06, -0.04)])
def test_plate_plane_and_measurement_covariance_against_independent_computations(tx, ty):
    from ballplate_common.camera_geometry import intersect_ball_plane

    cfg = CameraConfig.looking_down(distortion=(-0.1, 0.02, 0.0005, -0.001, 0.0), plate_surface_offset=0.01)
    tracker = BallTracker(cfg, TrackerConfig(sphere_correction=False, pixel_sigma=0.2))
    plane = tracker.plane(tx, ty)
    rng = np.random.default_rng(8)
    for _ in range(10):
        xn, yn = rng.uniform(-0.25, 0.25, 2)
        # the ray-plane intersection as geometry.intersect_ball_plane computes it in numpy
        ray = tracker.model.rays_world(np.array([[xn, yn]]))[0]
        expected = intersect_ball_plane(tracker.model.centre, ray, tx, ty, tracker.config.ball_radius, 0.01)
        assert plane.to_plate(plane.intersect(xn, yn)[0]) == pytest.approx(expected[:2], abs=1e-12)
        # analytic Jacobian: sigma^2 J J' against central differences of pixel -> plate (normalized
        # coordinates stepped by one pixel's worth, 1/f, as the covariance's pixel scale assumes)
        eps = 1e-6
        J = np.empty((2, 2))
        for k, focal in enumerate((cfg.fx, cfg.fy)):
            step = np.array([eps, 0.0] if k == 0 else [0.0, eps])
            hi = tracker._normalized_to_plate(plane, *(np.array([xn, yn]) + step))
            lo = tracker._normalized_to_plate(plane, *(np.array([xn, yn]) - step))
            J[:, k] = (np.array(hi) - np.array(lo)) / (2 * eps * focal)
        cov = tracker._measurement_covariance(plane, xn, yn)
        assert cov == pytest.approx(0.2**2 * J @ J.T, rel=1e-6, abs=1e-18)
