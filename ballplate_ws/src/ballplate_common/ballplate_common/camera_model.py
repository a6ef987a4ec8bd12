"""Pinhole camera model shared by the virtual camera (ballplate_sim) and the tracker.

One YAML schema, written by ``calibrate`` and read by the vision node and the virtual camera. It is
a ROS 2 parameters file whose ``camera`` mapping holds flat names, so a node can take it with
``--params-file`` as well::

    /**:
      ros__parameters:
        camera:
          width: 320            # px
          height: 240
          fx: 320.0             # px
          fy: 320.0
          cx: 159.5             # px (OpenCV convention: pixel centres at integer coordinates)
          cy: 119.5
          distortion: [k1, k2, p1, p2, k3]   # OpenCV plumb_bob
          rvec: [3.14159, 0, 0] # world -> camera rotation (Rodrigues), world = level plate frame
          tvec: [0, 0, 0.48]    # world -> camera translation, m: X_cam = R(rvec) X_world + tvec
          frame_id: camera_optical
          rate_hz: 120.0
          plate_size: 0.30      # m, square plate side
          plate_surface_offset: 0.0  # m, plate surface above the pivot along the plate normal

World frame: origin at the plate pivot, z up; with the plate level the plate frame coincides with
it. Default pose: 0.48 m above the plate centre looking straight down (Sect. 4.2), image right =
world +x, image up = world +y (camera x = +x, camera y = -y, optical axis = -z).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from ballplate_common.params import check_fields, read_section

CAMERA_FRAME = 'camera_optical'

#: Sect. 4.2: 320x240 at 120 Hz, 48 cm above the plate.
DEFAULT_WIDTH = 320
DEFAULT_HEIGHT = 240
DEFAULT_RATE_HZ = 120.0
DEFAULT_CAMERA_HEIGHT = 0.48
DEFAULT_PLATE_SIZE = 0.30
#: Field of view margin: the short image side sees this multiple of the plate side.
DEFAULT_FOV_MARGIN = 1.2

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-10)


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f'camera parameter {name!r} must be finite, got {value!r}')
    return value


@dataclass(frozen=True)
class CameraConfig:
    """Intrinsics, lens distortion and pose of the camera, plus the plate geometry it looks at."""

    width: int = DEFAULT_WIDTH
    height: int = DEFAULT_HEIGHT
    fx: float = 320.0
    fy: float = 320.0
    cx: float = (DEFAULT_WIDTH - 1) / 2.0
    cy: float = (DEFAULT_HEIGHT - 1) / 2.0
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    rvec: tuple[float, float, float] = (math.pi, 0.0, 0.0)
    tvec: tuple[float, float, float] = (0.0, 0.0, DEFAULT_CAMERA_HEIGHT)
    frame_id: str = CAMERA_FRAME
    rate_hz: float = DEFAULT_RATE_HZ
    plate_size: float = DEFAULT_PLATE_SIZE
    plate_surface_offset: float = 0.0

    def __post_init__(self) -> None:
        for name in ('width', 'height'):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or not 16 <= int(value) <= 8192:
                raise ValueError(f'camera {name} must be an integer in [16, 8192], got {value!r}')
            object.__setattr__(self, name, int(value))
        for name in ('fx', 'fy', 'rate_hz', 'plate_size'):
            value = _finite(name, getattr(self, name))
            if value <= 0.0:
                raise ValueError(f'camera parameter {name!r} must be > 0, got {value!r}')
            object.__setattr__(self, name, value)
        for name in ('cx', 'cy', 'plate_surface_offset'):
            object.__setattr__(self, name, _finite(name, getattr(self, name)))
        dist = tuple(_finite('distortion', v) for v in self.distortion)
        if len(dist) not in (4, 5):
            raise ValueError(
                f'camera distortion must be [k1, k2, p1, p2] or [k1, k2, p1, p2, k3], got {len(dist)} values'
            )
        object.__setattr__(self, 'distortion', dist + (0.0,) * (5 - len(dist)))
        for name in ('rvec', 'tvec'):
            vec = tuple(_finite(name, v) for v in getattr(self, name))
            if len(vec) != 3:
                raise ValueError(f'camera {name} must have 3 values, got {len(vec)}')
            object.__setattr__(self, name, vec)
        if not isinstance(self.frame_id, str) or not self.frame_id:
            raise ValueError('camera frame_id must be a non-empty string')

    # ------------------------------------------------------------------ constructors
    @classmethod
    def looking_down(
        cls,
        height_above_plate: float = DEFAULT_CAMERA_HEIGHT,
        plate_size: float = DEFAULT_PLATE_SIZE,
        width: int = DEFAULT_WIDTH,
        image_height: int = DEFAULT_HEIGHT,
        fov_margin: float = DEFAULT_FOV_MARGIN,
        plate_surface_offset: float = 0.0,
        **overrides: Any,
    ) -> CameraConfig:
        """Camera above the plate centre, optical axis straight down, the short image side seeing
        ``fov_margin`` x the plate side (the default gives f = 320 px for 0.30 m at 0.48 m)."""
        if height_above_plate <= 0 or fov_margin <= 0:
            raise ValueError('height_above_plate and fov_margin must be > 0')
        focal = (min(width, image_height) / 2.0) * height_above_plate / (plate_size * fov_margin / 2.0)
        values: dict[str, Any] = dict(
            width=width,
            height=image_height,
            fx=focal,
            fy=focal,
            cx=(width - 1) / 2.0,
            cy=(image_height - 1) / 2.0,
            rvec=(math.pi, 0.0, 0.0),
            tvec=(0.0, 0.0, height_above_plate + plate_surface_offset),
            plate_size=plate_size,
            plate_surface_offset=plate_surface_offset,
        )
        values.update(overrides)
        return cls(**values)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> CameraConfig:
        check_fields(cls, values, 'camera')
        clean: dict[str, Any] = {}  # __post_init__ checks each value
        for key, value in values.items():
            clean[key] = tuple(value) if isinstance(value, (list, tuple)) else value
        return cls(**clean)

    @classmethod
    def from_yaml(cls, path: str | Path) -> CameraConfig:
        return cls.from_mapping(read_section(path, 'camera'))

    def to_mapping(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        for key in ('distortion', 'rvec', 'tvec'):
            out[key] = [float(v) for v in out[key]]
        return out

    def to_yaml(self, path: str | Path, node: str = '/**', comment: str = '') -> None:
        doc = {node: {'ros__parameters': {'camera': self.to_mapping()}}}
        text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)
        with open(path, 'w', encoding='utf-8') as stream:
            if comment:
                stream.write(''.join(f'# {line}\n' for line in comment.splitlines()))
            stream.write(text)

    def replace(self, **changes: Any) -> CameraConfig:
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ matrices
    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def D(self) -> np.ndarray:
        return np.array(self.distortion, dtype=float)

    @property
    def R_cw(self) -> np.ndarray:
        """World -> camera rotation."""
        return cv2.Rodrigues(np.array(self.rvec, dtype=float))[0]

    @property
    def t_cw(self) -> np.ndarray:
        return np.array(self.tvec, dtype=float)

    @property
    def centre_world(self) -> np.ndarray:
        """Camera centre in the world frame."""
        return -self.R_cw.T @ self.t_cw

    @property
    def has_distortion(self) -> bool:
        return any(v != 0.0 for v in self.distortion)

    def camera_info(self) -> dict[str, Any]:
        """What a sensor_msgs/CameraInfo carries (row-major lists; plumb_bob)."""
        K = self.K
        P = np.hstack([K, np.zeros((3, 1))])
        return {
            'width': self.width,
            'height': self.height,
            'frame_id': self.frame_id,
            'distortion_model': 'plumb_bob',
            'D': [float(v) for v in self.distortion],
            'K': K.ravel().tolist(),
            'R': np.eye(3).ravel().tolist(),
            'P': P.ravel().tolist(),
        }


class CameraModel:
    """Projection and back-projection for one ``CameraConfig`` (cached matrices)."""

    def __init__(self, config: CameraConfig | None = None) -> None:
        self.config = config if config is not None else CameraConfig.looking_down()
        c = self.config
        self.K = c.K
        self.D = c.D
        self.R_cw = c.R_cw
        self.t_cw = c.t_cw
        self.rvec = np.array(c.rvec, dtype=float)
        self.centre = c.centre_world
        self.width, self.height = c.width, c.height
        # plain floats for the single-point paths the tracker takes per frame, where a numpy or
        # OpenCV call (~5-20 us of overhead) costs more than the arithmetic
        self.R_cw_rows = tuple(tuple(float(v) for v in row) for row in self.R_cw)
        self.t_cw_floats = tuple(float(v) for v in self.t_cw)
        cx, cy, cz = (float(v) for v in self.centre)
        self.centre_floats = (cx, cy, cz)
        self._intrinsics = (c.fx, c.fy, c.cx, c.cy)
        self._distortion = c.distortion if c.has_distortion else None

    # world -> pixel ------------------------------------------------------------
    def world_to_camera(self, points_world: np.ndarray) -> np.ndarray:
        pts = np.asarray(points_world, dtype=float).reshape(-1, 3)
        return pts @ self.R_cw.T + self.t_cw

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) of world points, with lens distortion."""
        pts = np.asarray(points_world, dtype=float).reshape(-1, 1, 3)
        px, _ = cv2.projectPoints(pts, self.rvec, self.t_cw, self.K, self.D)
        return px.reshape(-1, 2)

    def camera_point(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """One world point in the camera frame (floats)."""
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self.R_cw_rows
        tx, ty, tz = self.t_cw_floats
        return (r00 * x + r01 * y + r02 * z + tx, r10 * x + r11 * y + r12 * z + ty, r20 * x + r21 * y + r22 * z + tz)

    def project_point(self, x: float, y: float, z: float) -> tuple[float, float]:
        """Distorted pixel (u, v) of one world point: ``project`` for a single point, in floats
        (the plumb_bob model as OpenCV applies it)."""
        X, Y, Z = self.camera_point(x, y, z)
        if not Z > 0.0:
            raise ValueError('the point is not in front of the camera')
        return self.normalized_point_to_pixel(X / Z, Y / Z)

    def normalized_point_to_pixel(self, xn: float, yn: float) -> tuple[float, float]:
        fx, fy, cx, cy = self._intrinsics
        if self._distortion is not None:
            k1, k2, p1, p2, k3 = self._distortion
            r2 = xn * xn + yn * yn
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xn, yn = (
                xn * radial + 2.0 * p1 * xn * yn + p2 * (r2 + 2.0 * xn * xn),
                yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xn * yn,
            )
        return fx * xn + cx, fy * yn + cy

    def undistort_point(self, u: float, v: float) -> tuple[float, float]:
        """``undistort_normalized`` for one pixel, as floats (no OpenCV call without distortion)."""
        if not (math.isfinite(u) and math.isfinite(v)):
            raise ValueError('pixel coordinates must be finite')
        if self._distortion is None:
            fx, fy, cx, cy = self._intrinsics
            return (u - cx) / fx, (v - cy) / fy
        xn = self.undistort_normalized(np.array([[u, v]]))[0]
        return float(xn[0]), float(xn[1])

    def normalized_to_pixel(self, xn: np.ndarray) -> np.ndarray:
        """Ideal normalized image coordinates (N, 2) -> distorted pixels (N, 2)."""
        xn = np.asarray(xn, dtype=float).reshape(-1, 2)
        pts = np.hstack([xn, np.ones((len(xn), 1))]).reshape(-1, 1, 3)
        px, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.K, self.D)
        return px.reshape(-1, 2)

    # pixel -> ray --------------------------------------------------------------
    def undistort_normalized(self, pixels: np.ndarray) -> np.ndarray:
        """Distorted pixels (N, 2) -> ideal normalized coordinates (N, 2) (iterated to 1e-10)."""
        px = np.asarray(pixels, dtype=float).reshape(-1, 1, 2)
        if not np.all(np.isfinite(px)):
            raise ValueError('pixel coordinates must be finite')
        out = cv2.undistortPoints(px, self.K, self.D, criteria=_UNDISTORT_CRITERIA)
        return out.reshape(-1, 2)

    def rays_world(self, normalized: np.ndarray) -> np.ndarray:
        """Unit ray directions (N, 3) in the world frame for normalized coordinates (N, 2)."""
        xn = np.asarray(normalized, dtype=float).reshape(-1, 2)
        d_cam = np.hstack([xn, np.ones((len(xn), 1))])
        d_world = d_cam @ self.R_cw  # R_cw.T @ d for each row
        return d_world / np.linalg.norm(d_world, axis=1, keepdims=True)

    def pixel_rays_table(self) -> np.ndarray:
        """Ideal normalized coordinates of every pixel centre, shape (H, W, 2), float32."""
        u, v = np.meshgrid(np.arange(self.width, dtype=float), np.arange(self.height, dtype=float))
        px = np.stack([u.ravel(), v.ravel()], axis=1)
        if self.config.has_distortion:
            xn = self.undistort_normalized(px)
        else:
            xn = np.stack([(px[:, 0] - self.K[0, 2]) / self.K[0, 0], (px[:, 1] - self.K[1, 2]) / self.K[1, 1]], axis=1)
        return xn.reshape(self.height, self.width, 2).astype(np.float32)
