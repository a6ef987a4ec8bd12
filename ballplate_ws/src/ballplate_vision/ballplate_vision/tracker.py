"""The camera path as one pure core: image + plate angles -> ball state in the plate frame.

Per frame (``BallTracker.process``):

1. While tracking, predict the filter to the frame time, project the predicted ball centre
   (eq. 2 with the current plate angles) and search a region of interest around it whose size
   follows the predicted pixel uncertainty; when lost, search the full frame.
2. Detect blobs (``detection``), best first; for each: undistort the centroid, correct the
   sphere's perspective centroid offset (``geometry.correct_sphere_centroid``), intersect the
   ray with the tilted plate plane raised by the ball radius, reject it if it is off the plate.
3. Fuse the plate-frame position in the Kalman filter (``estimator``), gated by Mahalanobis
   distance; its covariance comes from ``pixel_sigma`` through the ray-plane Jacobian.
4. Coast on prediction through missed frames; declare the ball lost after ``lost_timeout``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from ballplate_common.camera_geometry import PlatePlane, sphere_centroid_scale
from ballplate_common.camera_model import CameraConfig, CameraModel
from ballplate_common.params import PlantParams

from .detection import BallDetector, DetectorConfig, check_image
from .estimator import BallKalmanFilter, FilterConfig


class TrackStatus(StrEnum):
    LOST = 'lost'  # no estimate; full-frame search
    TRACKING = 'tracking'  # this frame's measurement was fused
    COASTING = 'coasting'  # no (accepted) measurement this frame; prediction within timeout


@dataclass(frozen=True)
class TrackerConfig:
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    ball_radius: float = PlantParams().r
    pixel_sigma: float = 0.15  # px, centroid noise (measured on rendered frames: ~0.05)
    lost_timeout: float = 0.1  # s without an accepted measurement -> lost
    reinit_after_rejections: int = 3  # consecutive gated-out detections -> restart the track
    roi_sigmas: float = 5.0  # ROI half-size: this many predicted pixel std devs ...
    roi_margin_px: float = 6.0  # ... plus the ball radius and this margin
    roi_max_half_px: float = 60.0
    plate_margin: float = 0.01  # m: accept ball centres up to this far off the plate edge
    sphere_correction: bool = True  # undo the perspective centroid offset of a sphere

    def __post_init__(self) -> None:
        for name in ('ball_radius', 'pixel_sigma', 'lost_timeout', 'roi_sigmas', 'roi_max_half_px'):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f'tracker parameter {name!r} must be finite and > 0, got {value!r}')
        if int(self.reinit_after_rejections) < 1:
            raise ValueError('reinit_after_rejections must be >= 1')


@dataclass
class TrackResult:
    status: TrackStatus
    stamp: float
    position: np.ndarray | None = None  # [x, y] m, plate frame (ball centre)
    velocity: np.ndarray | None = None  # [vx, vy] m/s, plate frame
    position_covariance: np.ndarray | None = None
    velocity_covariance: np.ndarray | None = None
    measurement: np.ndarray | None = None  # this frame's plate-frame measurement, if any
    pixel: tuple[float, float] | None = None  # detected centroid
    roi: tuple[int, int, int, int] | None = None  # searched region (None: full frame)
    candidates: int = 0
    rejected: bool = False  # a detection was gated out


class BallTracker:
    def __init__(self, camera: CameraConfig | None = None, config: TrackerConfig | None = None) -> None:
        self.camera = camera if camera is not None else CameraConfig.looking_down()
        self.config = config if config is not None else TrackerConfig()
        self.model = CameraModel(self.camera)
        self.detector = BallDetector(self.config.detector)
        self.filter = BallKalmanFilter(self.config.filter)
        self._focal = 0.5 * (self.camera.fx + self.camera.fy)
        self._last_accept: float | None = None
        self.status = TrackStatus.LOST

    def reset(self) -> None:
        self.filter.reset()
        self._last_accept = None
        self.status = TrackStatus.LOST

    # geometry ---------------------------------------------------------------------
    def plane(self, theta_x: float, theta_y: float) -> PlatePlane:
        return PlatePlane(
            self.model.centre_floats,
            self.model.R_cw_rows,
            theta_x,
            theta_y,
            self.camera.plate_surface_offset,
            self.config.ball_radius,
        )

    def pixel_to_plate(self, u: float, v: float, theta_x: float, theta_y: float) -> np.ndarray:
        """Ball centre [x, y] (plate frame) from its image centroid (u, v) (distorted pixels)."""
        return np.array(self._normalized_to_plate(self.plane(theta_x, theta_y), *self.model.undistort_point(u, v)))

    def _normalized_to_plate(self, plane: PlatePlane, xn: float, yn: float) -> tuple[float, float]:
        if not self.config.sphere_correction:
            return plane.to_plate(plane.intersect(xn, yn)[0])
        p, _, _ = plane.intersect(xn, yn)
        o = plane.origin
        distance = math.sqrt((p[0] - o[0]) ** 2 + (p[1] - o[1]) ** 2 + (p[2] - o[2]) ** 2)
        scale = sphere_centroid_scale(math.hypot(xn, yn), distance, self.config.ball_radius)
        return plane.to_plate(plane.intersect(xn * scale, yn * scale)[0])

    def _measurement_covariance(self, plane: PlatePlane, xn: float, yn: float) -> np.ndarray:
        """pixel_sigma^2 J J' with J the Jacobian of the plate position w.r.t. the pixel (the ray-
        plane intersection differentiated: dp/dxn_k = s (m_k - d (n.m_k)/(n.d)), m_k = dd/dxn_k;
        pixels to normalized by 1/f; the sphere correction changes J by < 0.1 % and is left out)."""
        _, s, d = plane.intersect(xn, yn)
        n = plane.normal
        nd = n[0] * d[0] + n[1] * d[1] + n[2] * d[2]
        columns = []
        for m, focal in zip(self.model.R_cw_rows[:2], (self.camera.fx, self.camera.fy), strict=True):
            k = (n[0] * m[0] + n[1] * m[1] + n[2] * m[2]) / nd
            dz = plane.to_plate((s * (m[0] - d[0] * k), s * (m[1] - d[1] * k), s * (m[2] - d[2] * k)))
            columns.append((dz[0] / focal, dz[1] / focal))
        (a, c), (b, e) = columns  # J = [[a, b], [c, e]]
        var = self.config.pixel_sigma**2
        cross = var * (a * c + b * e)
        return np.array([[var * (a * a + b * b), cross], [cross, var * (c * c + e * e)]])

    def _radius_px(self, plane: PlatePlane, x: float, y: float) -> float:
        depth = self.model.camera_point(*plane.centre_world(x, y))[2]
        return self._focal * self.config.ball_radius / depth

    def expected_radius_px(self, x: float, y: float, theta_x: float, theta_y: float) -> float:
        return self._radius_px(self.plane(theta_x, theta_y), x, y)

    # per frame --------------------------------------------------------------------
    def process(self, image: np.ndarray, stamp: float, theta_x: float, theta_y: float) -> TrackResult:
        check_image(image, self.camera.width, self.camera.height)
        for name, value in (('stamp', stamp), ('theta_x', theta_x), ('theta_y', theta_y)):
            if not math.isfinite(value):
                raise ValueError(f'{name} must be finite, got {value!r}')
        cfg = self.config
        f = self.filter
        if f.t is not None and stamp - f.t > cfg.filter.max_dt:  # f.t is None until initialised
            self.reset()
        if f.t is not None and stamp < f.t:
            raise ValueError(f'frame stamp {stamp} is older than the last one ({f.t})')
        plane = self.plane(theta_x, theta_y)
        roi = None
        prediction_px = None
        if f.initialised:
            x_pred, P_pred = f.predicted(stamp)
            xp, yp = float(x_pred[0]), float(x_pred[3])
            px = self.model.project_point(*plane.centre_world(xp, yp))
            radius_px = self._radius_px(plane, xp, yp)
            metres_per_px = cfg.ball_radius / radius_px
            sigma_px = math.sqrt(max(P_pred[0, 0], P_pred[3, 3])) / metres_per_px
            half = min(cfg.roi_sigmas * sigma_px + radius_px + cfg.roi_margin_px, cfg.roi_max_half_px)
            roi = (
                int(math.floor(px[0] - half)),
                int(math.floor(px[1] - half)),
                int(math.ceil(px[0] + half)) + 1,
                int(math.ceil(px[1] + half)) + 1,
            )
            prediction_px = px
        else:
            radius_px = self._radius_px(plane, 0.0, 0.0)
        blobs = self.detector.detect(image, radius_px, roi=roi, prediction=prediction_px)
        result = TrackResult(status=TrackStatus.LOST, stamp=stamp, roi=roi, candidates=len(blobs))
        limit = self.camera.plate_size / 2.0 + cfg.plate_margin
        for blob in blobs:
            xn, yn = self.model.undistort_point(blob.u, blob.v)
            try:
                zx, zy = self._normalized_to_plate(plane, xn, yn)
            except ValueError:
                continue
            if abs(zx) > limit or abs(zy) > limit:
                continue  # a look-alike off the plate
            z = np.array([zx, zy])
            R = self._measurement_covariance(plane, xn, yn)
            result.measurement, result.pixel = z, (blob.u, blob.v)
            if not f.initialised:
                f.initialise(stamp, z, R)
                accepted = True
            else:
                accepted = f.update(stamp, z, R)
                if not accepted and f.rejected_in_a_row >= cfg.reinit_after_rejections:
                    f.initialise(stamp, z, R)  # the ball really is somewhere else
                    accepted = True
            result.rejected = not accepted
            if accepted:
                self._last_accept = stamp
            break
        if f.initialised and result.measurement is None:
            f.predict(stamp)
        if f.initialised and self._last_accept is not None and stamp - self._last_accept > cfg.lost_timeout:
            self.reset()
        if not f.initialised:
            self.status = TrackStatus.LOST
        else:
            self.status = TrackStatus.TRACKING if self._last_accept == stamp else TrackStatus.COASTING
            result.position = f.position
            result.velocity = f.velocity
            result.position_covariance = f.position_covariance
            result.velocity_covariance = f.velocity_covariance
        result.status = self.status
        return result
