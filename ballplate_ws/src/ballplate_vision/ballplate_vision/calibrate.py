"""Camera calibration CLI: intrinsics from checkerboard images, pose from a board on the level plate.

Both steps read and write the camera YAML of ``camera_model`` (the schema the vision node and the
virtual camera read)::

    calibrate intrinsics --images 'shots/*.png' --board 9x6 --square 0.025 \\
        [--base camera.yaml] --output camera.yaml
    calibrate pose --image level.png --board 9x6 --square 0.025 --origin -0.1 -0.0625 \\
        [--yaw 0] --base camera.yaml --output camera.yaml

``intrinsics`` runs cv2.calibrateCamera (k3 fixed at 0 unless --k3) and keeps the pose of
``--base``. ``pose`` puts the board's first inner corner at ``--origin`` (x, y in the plate frame,
m) on the plate surface (z = plate_surface_offset), its columns along the plate's x axis rotated
by ``--yaw`` about z, levels the plate (theta = 0 so plate frame = world frame) and runs
cv2.solvePnP; which corner OpenCV's ordering starts at (four choices, two of them mirrored) is
resolved with the base pose (the ordering closest to where the base pose projects the corners).
"""

from __future__ import annotations

import argparse
import glob
import math
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from ballplate_common.camera_model import CameraConfig, CameraModel

_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)


@dataclass(frozen=True)
class IntrinsicsResult:
    K: np.ndarray
    D: np.ndarray
    rms_px: float
    used: int  # images with a detected board


@dataclass(frozen=True)
class PoseResult:
    rvec: np.ndarray
    tvec: np.ndarray
    reprojection_rms_px: float


def parse_board(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split('x'))
    except ValueError:
        raise ValueError(f'board must be COLSxROWS inner corners, e.g. 9x6, got {text!r}') from None
    if cols < 3 or rows < 3:
        raise ValueError('board needs at least 3x3 inner corners')
    return cols, rows


def board_points(board: tuple[int, int], square: float) -> np.ndarray:
    """Inner corners in the board's own frame, OpenCV's order (row by row, cols per row)."""
    cols, rows = board
    j, i = np.mgrid[0:rows, 0:cols]
    return np.stack([i.ravel() * square, j.ravel() * square, np.zeros(cols * rows)], axis=1)


def find_corners(image: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    found, corners = cv2.findChessboardCorners(
        grey, board, flags=cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_NORMALIZE_IMAGE
    )
    if not found:
        return None
    corners = cv2.cornerSubPix(grey, corners, (5, 5), (-1, -1), _SUBPIX_CRITERIA)
    return corners.reshape(-1, 2)


def calibrate_intrinsics(
    images: Iterable[np.ndarray], board: tuple[int, int], square: float, fix_k3: bool = True
) -> IntrinsicsResult:
    object_points, image_points, size = [], [], None
    for image in images:
        if size is None:
            size = (image.shape[1], image.shape[0])
        elif (image.shape[1], image.shape[0]) != size:
            raise ValueError('all calibration images must have the same size')
        corners = find_corners(image, board)
        if corners is not None:
            object_points.append(board_points(board, square).astype(np.float32))
            image_points.append(corners.astype(np.float32))
    if size is None or len(image_points) < 3:  # size is None: no images at all
        raise ValueError(f'the board was found in {len(image_points)} image(s); need at least 3')
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    rms, K, D, _, _ = cv2.calibrateCamera(object_points, image_points, size, None, None, flags=flags)
    return IntrinsicsResult(K=K, D=D.reshape(-1)[:5], rms_px=float(rms), used=len(image_points))


def plate_board_points(
    config: CameraConfig, board: tuple[int, int], square: float, origin: Sequence[float], yaw: float = 0.0
) -> np.ndarray:
    """The board's inner corners in the (level) plate frame."""
    c, s = math.cos(yaw), math.sin(yaw)
    local = board_points(board, square)
    pts = np.empty_like(local)
    pts[:, 0] = origin[0] + c * local[:, 0] - s * local[:, 1]
    pts[:, 1] = origin[1] + s * local[:, 0] + c * local[:, 1]
    pts[:, 2] = config.plate_surface_offset
    return pts


def calibrate_pose(
    image: np.ndarray,
    config: CameraConfig,
    board: tuple[int, int],
    square: float,
    origin: Sequence[float],
    yaw: float = 0.0,
) -> PoseResult:
    """Camera pose (world -> camera) from a board lying on the level plate; config gives K, D
    and the approximate pose that picks between the board's two orderings."""
    corners = find_corners(image, board)
    if corners is None:
        raise ValueError('checkerboard not found in the pose image')
    obj = plate_board_points(config, board, square, origin, yaw)
    # OpenCV may start the grid at any corner (two of the four orderings are mirror images, which
    # a planar PnP fits just as well from below the plate): take the ordering the base pose predicts
    nominal = CameraModel(config).project(obj)
    cols, rows = board
    grid = corners.reshape(rows, cols, 2)
    orderings = [grid, grid[::-1, ::-1], grid[:, ::-1], grid[::-1, :]]
    corners = min(
        (g.reshape(-1, 2) for g in orderings), key=lambda c: float(np.sum(np.linalg.norm(c - nominal, axis=1)))
    ).copy()
    ok, rvec, tvec = cv2.solvePnP(obj, corners, config.K, config.D, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise ValueError('solvePnP failed')
    rvec, tvec = cv2.solvePnPRefineLM(obj, corners, config.K, config.D, rvec, tvec)
    projected, _ = cv2.projectPoints(obj, rvec, tvec, config.K, config.D)
    rms = float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - corners) ** 2, axis=1))))
    return PoseResult(rvec=rvec.reshape(3), tvec=tvec.reshape(3), reprojection_rms_px=rms)


def _read_image(path: str) -> np.ndarray:
    image = cv2.imread(path, cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f'cannot read image {path!r}')
    return image


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='calibrate', description=__doc__.split('\n\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)
    for name in ('intrinsics', 'pose'):
        p = sub.add_parser(name)
        p.add_argument('--board', default='9x6', help='inner corners COLSxROWS (default 9x6)')
        p.add_argument('--square', type=float, default=0.025, help='square side, m (default 0.025)')
        p.add_argument('--base', help='camera YAML to start from (default: the nominal 48 cm camera)')
        p.add_argument('--output', required=True, help='camera YAML to write')
    sub.choices['intrinsics'].add_argument('--images', required=True, nargs='+', help='image files or glob patterns')
    sub.choices['intrinsics'].add_argument('--k3', action='store_true', help='also estimate k3')
    sub.choices['pose'].add_argument('--image', required=True)
    sub.choices['pose'].add_argument(
        '--origin',
        type=float,
        nargs=2,
        required=True,
        metavar=('X', 'Y'),
        help="plate-frame position of the board's first inner corner, m",
    )
    sub.choices['pose'].add_argument('--yaw', type=float, default=0.0, help='board yaw on the plate, rad')
    args = parser.parse_args(argv)
    try:
        board = parse_board(args.board)
        if not (math.isfinite(args.square) and args.square > 0):
            raise ValueError('--square must be > 0')
        base = CameraConfig.from_yaml(args.base) if args.base else CameraConfig.looking_down()
        if args.command == 'intrinsics':
            paths = sorted({p for pattern in args.images for p in (glob.glob(pattern) or [pattern])})
            images = [_read_image(p) for p in paths]
            res = calibrate_intrinsics(images, board, args.square, fix_k3=not args.k3)
            size = (images[0].shape[1], images[0].shape[0])
            out = base.replace(
                width=size[0],
                height=size[1],
                fx=float(res.K[0, 0]),
                fy=float(res.K[1, 1]),
                cx=float(res.K[0, 2]),
                cy=float(res.K[1, 2]),
                distortion=tuple(float(v) for v in res.D),
            )
            note = f'intrinsics from {res.used}/{len(images)} images, RMS reprojection {res.rms_px:.3f} px'
        else:
            pose = calibrate_pose(_read_image(args.image), base, board, args.square, args.origin, args.yaw)
            out = base.replace(rvec=tuple(float(v) for v in pose.rvec), tvec=tuple(float(v) for v in pose.tvec))
            note = f'pose from {args.image}, RMS reprojection {pose.reprojection_rms_px:.3f} px'
        out.to_yaml(args.output, comment=f'written by ballplate_vision calibrate: {note}')
    except (ValueError, OSError) as err:
        print(f'calibrate: error: {err}', file=sys.stderr)
        return 2
    print(f'{note}; wrote {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
