"""Calibration CLI on checkerboards the virtual camera renders from a known (perturbed) camera."""

import math

import cv2
import numpy as np
import pytest

from ballplate_common.camera_geometry import ball_centre_world, plate_rotation
from ballplate_common.camera_model import CameraConfig, CameraModel
from ballplate_sim.camera import RenderConfig, VirtualCamera
from ballplate_vision.calibrate import board_points, main, parse_board
from ballplate_vision.tracker import BallTracker

BOARD, SQUARE = (9, 6), 0.025
ORIGIN = (-0.1, -0.0625)  # first inner corner on the plate: the board centred on it
TRUTH = CameraConfig.looking_down(
    distortion=(-0.18, 0.06, 0.0008, -0.0005, 0.0), rvec=(math.pi + 0.02, -0.015, 0.01), tvec=(0.004, -0.003, 0.476)
)


@pytest.fixture(scope='module')
def calibrated(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('calib')
    cam = VirtualCamera(TRUTH, RenderConfig(noise_sigma=1.5))
    rng = np.random.default_rng(1)
    for k in range(12):  # boards held at random poses above the plate
        a, b = rng.uniform(-0.5, 0.5, 2)
        yaw = rng.uniform(-0.3, 0.3)
        c, s = math.cos(yaw), math.sin(yaw)
        R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ plate_rotation(a, b)
        centre = np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.03), rng.uniform(0.0, 0.12)])
        origin = centre - R @ np.array([4 * SQUARE, 2.5 * SQUARE, 0])
        cv2.imwrite(str(tmp / f'board_{k:02d}.png'), cam.render_checkerboard(R, origin, BOARD, SQUARE, rng=k))
    level = cam.render_checkerboard(np.eye(3), np.array([*ORIGIN, 0.0]), BOARD, SQUARE, rng=99)
    cv2.imwrite(str(tmp / 'level.png'), level)
    common = ['--board', '9x6', '--square', str(SQUARE)]
    assert main(['intrinsics', '--images', str(tmp / 'board_*.png'), '--output', str(tmp / 'k.yaml')] + common) == 0
    assert (
        main(
            [
                'pose',
                '--image',
                str(tmp / 'level.png'),
                '--origin',
                *map(str, ORIGIN),
                '--base',
                str(tmp / 'k.yaml'),
                '--output',
                str(tmp / 'camera.yaml'),
            ]
            + common
        )
        == 0
    )
    return CameraConfig.from_yaml(tmp / 'camera.yaml')


def test_intrinsics_recovered(calibrated):
    assert calibrated.fx == pytest.approx(TRUTH.fx, rel=0.005)
    assert calibrated.fy == pytest.approx(TRUTH.fy, rel=0.005)
    assert calibrated.cx == pytest.approx(TRUTH.cx, abs=1.0)
    assert calibrated.cy == pytest.approx(TRUTH.cy, abs=1.0)
    assert calibrated.distortion[0] == pytest.approx(TRUTH.distortion[0], abs=0.02)


def test_pose_recovered(calibrated):
    R_est, R_true = calibrated.R_cw, TRUTH.R_cw
    angle = math.degrees(math.acos(min(1.0, (np.trace(R_est @ R_true.T) - 1) / 2)))
    assert angle < 0.4  # measured 0.21 deg
    assert np.linalg.norm(calibrated.centre_world - TRUTH.centre_world) < 3e-3  # measured 1.3 mm


def test_calibrated_model_locates_the_ball_to_a_fraction_of_a_millimetre(calibrated):
    tracker, truth = BallTracker(calibrated), CameraModel(TRUTH)
    errs = []
    for x in np.linspace(-0.13, 0.13, 5):
        for y in np.linspace(-0.13, 0.13, 5):
            u, v = truth.project(ball_centre_world(x, y, 0, 0, 0.013))[0]
            errs.append(np.linalg.norm(tracker.pixel_to_plate(u, v, 0, 0) - [x, y]))
    assert max(errs) < 0.5e-3  # measured 0.21 mm


def test_yaml_round_trip(tmp_path):
    TRUTH.to_yaml(tmp_path / 'c.yaml')
    assert CameraConfig.from_yaml(tmp_path / 'c.yaml') == TRUTH
    (tmp_path / 'bad.yaml').write_text('camera: {fx: 300, fz: 1}\n')
    with pytest.raises(ValueError, match='fz'):
        CameraConfig.from_yaml(tmp_path / 'bad.yaml')


def test_board_conventions_and_errors(tmp_path, capsys):
    assert parse_board('9x6') == (9, 6)
    pts = board_points((9, 6), 0.025)
    assert pts[1] == pytest.approx([0.025, 0, 0]) and pts[9] == pytest.approx([0, 0.025, 0])
    with pytest.raises(ValueError, match='COLSxROWS'):
        parse_board('nine')
    blank = tmp_path / 'blank.png'
    cv2.imwrite(str(blank), np.zeros((240, 320, 3), np.uint8))
    assert main(['pose', '--image', str(blank), '--origin', '0', '0', '--output', str(tmp_path / 'o.yaml')]) == 2
    assert 'not found' in capsys.readouterr().err
