"""Virtual camera: renders the tilted plate and the ball as the overhead camera of Sect. 4.2 sees them.

Pure numpy/OpenCV, no rclpy. Geometry (shared with the tracker through
``ballplate_common.camera_model``): world z up with the plate pivot at the origin, plate frame =
world rotated by R_1^0 = Rx(theta_x) Ry(theta_y) (eq. 2), ball centre at [x, y, h + r] in the plate
frame. The camera is a pinhole with OpenCV plumb_bob distortion; by default 0.48 m above the plate
centre looking down, 320x240, f = 320 px (the 240 px side sees 0.36 m at the plate).

Cost: the plate and background are cached and redrawn only when the plate's projected corners
move by more than ``RenderConfig.background_tolerance_px``; the ball is ray-cast per pixel in a
region of interest only (exact sphere silhouette, analytic anti-aliasing, Lambert + Blinn shading,
exposure blur as the mean of ``blur_substeps`` sub-positions); sensor noise is a random window
into a pre-drawn noise bank (Gaussian, ``noise_sigma`` DN), added with saturating OpenCV ops.

``render(q, qd, rng)`` takes q = [x, y, theta_x, theta_y] and qd = its time derivative (the
paper's generalized coordinates) at the middle of the exposure.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from ballplate_common.camera_geometry import PlatePlane, ball_centre_world, plate_rotation
from ballplate_common.camera_model import CameraConfig, CameraModel
from ballplate_common.params import PlantParams

_SHIFT = 4  # fixed-point bits for sub-pixel OpenCV drawing
_SCALE = float(1 << _SHIFT)


@dataclass(frozen=True)
class Distractor:
    """A blob drawn into the background (pixels): ball-coloured by default."""

    centre_px: tuple[float, float] = (30.0, 40.0)
    radius_px: float = 9.0
    bgr: tuple[int, int, int] | None = None  # None: the ball's colour
    aspect: float = 1.0  # > 1: an elongated ellipse (wrong shape)


@dataclass(frozen=True)
class RenderConfig:
    """Scene appearance and sensor effects of the virtual camera."""

    ball_radius: float = PlantParams().r
    ball_bgr: tuple[int, int, int] = (30, 110, 235)  # orange-painted ball
    plate_bgr: tuple[int, int, int] = (70, 66, 62)  # dark grey plate
    grid_bgr: tuple[int, int, int] = (96, 92, 88)  # plate texture: grid lines
    grid_spacing: float = 0.05  # m
    edge_bgr: tuple[int, int, int] = (190, 190, 190)  # light plate border
    edge_width: float = 0.006  # m
    light_dir_world: tuple[float, float, float] = (0.35, 0.45, 1.0)
    ambient: float = 0.40
    diffuse: float = 0.60
    specular: float = 0.35
    shininess: float = 30.0
    noise_sigma: float = 2.0  # DN, Gaussian read noise
    exposure_s: float = 0.004  # exposure time, s (must be < 1/rate)
    blur_substeps: int = 5  # sub-positions integrated over the exposure
    clutter: bool = True  # random shapes outside the plate
    clutter_count: int = 40
    distractors: tuple[Distractor, ...] = ()
    background_tolerance_px: float = 0.25  # px of plate-corner motion before a redraw
    seed: int = 0  # clutter layout and noise bank

    def __post_init__(self) -> None:
        for name in ('ball_radius', 'grid_spacing', 'shininess'):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f'render parameter {name!r} must be finite and > 0, got {value!r}')
        for name in (
            'ambient',
            'diffuse',
            'specular',
            'noise_sigma',
            'exposure_s',
            'edge_width',
            'background_tolerance_px',
        ):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f'render parameter {name!r} must be finite and >= 0, got {value!r}')
        if int(self.blur_substeps) < 1:
            raise ValueError('blur_substeps must be >= 1')


class VirtualCamera:
    """``VirtualCamera(camera_config, render_config).render(q, qd, rng) -> (H, W, 3) uint8 BGR``."""

    def __init__(self, camera: CameraConfig | None = None, render: RenderConfig | None = None) -> None:
        self.camera = camera if camera is not None else CameraConfig.looking_down()
        self.config = render if render is not None else RenderConfig()
        if self.config.exposure_s >= 1.0 / self.camera.rate_hz:
            raise ValueError(f'exposure {self.config.exposure_s} s does not fit a frame at {self.camera.rate_hz} Hz')
        self.model = CameraModel(self.camera)
        self._rays = self.model.pixel_rays_table()  # ideal normalized coords per pixel
        light = np.asarray(self.config.light_dir_world, dtype=float)
        self._light_world = light / np.linalg.norm(light)
        self._light_cam = self.model.R_cw @ self._light_world
        self._ball_bgr = np.asarray(self.config.ball_bgr, dtype=np.float32)
        self._focal = 0.5 * (self.camera.fx + self.camera.fy)
        rng = np.random.default_rng(self.config.seed)
        self._clutter = self._draw_clutter(rng)
        self._noise_pos, self._noise_neg = self._noise_bank(rng)
        self._bg_key: np.ndarray | None = None
        self._bg: np.ndarray | None = None
        self.background_renders = 0
        self.use_numba = True

    # ------------------------------------------------------------------ public API
    def camera_info(self) -> dict[str, Any]:
        return self.camera.camera_info()

    def ball_centre_pixel(self, q: Sequence[float]) -> np.ndarray:
        """Exact (distorted) pixel projection of the ball centre for q = [x, y, theta_x, theta_y]."""
        x, y, tx, ty = _state(q, 'q')
        c = ball_centre_world(x, y, tx, ty, self.config.ball_radius, self.camera.plate_surface_offset)
        return self.model.project(c)[0]

    def ball_radius_px(self, q: Sequence[float]) -> float:
        x, y, tx, ty = _state(q, 'q')
        c = ball_centre_world(x, y, tx, ty, self.config.ball_radius, self.camera.plate_surface_offset)
        depth = float((self.model.world_to_camera(c))[0, 2])
        return self._focal * self.config.ball_radius / depth

    def render(
        self,
        q: Sequence[float],
        qd: Sequence[float] | None = None,
        rng: np.random.Generator | int | None = None,
        occluders: Sequence[np.ndarray] = (),
        ball_visible: bool = True,
    ) -> np.ndarray:
        """One frame: plate and clutter, the ball blurred over the exposure, sensor noise.

        ``occluders``: pixel polygons (N, 2) drawn over everything (a hand, say).
        """
        x, y, tx, ty = _state(q, 'q')
        rates = _state(qd, 'qd') if qd is not None else (0.0, 0.0, 0.0, 0.0)
        if not isinstance(rng, np.random.Generator):
            rng = np.random.default_rng(rng)
        frame = self._background(tx, ty).copy()
        if ball_visible:
            self._draw_ball(frame, (x, y, tx, ty), rates)
        for poly in occluders:
            pts = np.round(np.asarray(poly, dtype=float).reshape(-1, 2) * _SCALE).astype(np.int32)
            cv2.fillPoly(frame, [pts], (40, 45, 50), cv2.LINE_AA, _SHIFT)
        if self.config.noise_sigma > 0:
            h, w = self.camera.height, self.camera.width
            pad_y = self._noise_pos.shape[0] - h
            pad_x = self._noise_pos.shape[1] - w
            # one window of the bank per frame: positive and negative parts of the same field
            oy, ox = int(rng.integers(0, pad_y + 1)), int(rng.integers(0, pad_x + 1))
            cv2.add(frame, self._noise_pos[oy : oy + h, ox : ox + w], dst=frame)
            cv2.subtract(frame, self._noise_neg[oy : oy + h, ox : ox + w], dst=frame)
        return frame

    # ------------------------------------------------------------------ planar patterns (calibration)
    def render_plane_pattern(
        self,
        R_plane: np.ndarray,
        origin: np.ndarray,
        pattern,
        backdrop: float = 110.0,
        supersample: int = 3,
        rng: np.random.Generator | int | None = None,
    ) -> np.ndarray:
        """Render a textured plane (slow, exact): world point = origin + R_plane @ [a, b, 0].

        ``pattern(a, b) -> intensity in [0, 255] or NaN`` (NaN: off the pattern, shows backdrop).
        Supersampled ``supersample``^2 per pixel; noise as in ``render``. Grey BGR output.
        """
        if not isinstance(rng, np.random.Generator):
            rng = np.random.default_rng(rng)
        h, w = self.camera.height, self.camera.width
        n = int(supersample)
        offs = (np.arange(n) + 0.5) / n - 0.5
        acc = np.zeros((h, w))
        R_plane = np.asarray(R_plane, dtype=float)
        origin = np.asarray(origin, dtype=float)
        normal = R_plane[:, 2]
        cam = self.model.centre
        for dy in offs:
            for dx in offs:
                rays = self._subpixel_rays(float(dx), float(dy))
                denom = rays @ normal
                with np.errstate(divide='ignore', invalid='ignore'):
                    s = ((origin - cam) @ normal) / denom
                hit = cam + s[:, None] * rays
                local = (hit - origin) @ R_plane
                value = pattern(local[:, 0], local[:, 1])
                value = np.where(np.isfinite(value) & (s > 0), value, backdrop)
                acc += value.reshape(h, w)
        img = np.clip(acc / (n * n) + rng.normal(0.0, self.config.noise_sigma, (h, w)), 0, 255)
        return cv2.cvtColor(np.round(img).astype(np.uint8), cv2.COLOR_GRAY2BGR)

    def _subpixel_rays(self, dx: float, dy: float) -> np.ndarray:
        """World ray directions through every pixel centre shifted by (dx, dy), cached."""
        cache = self.__dict__.setdefault('_ray_cache', {})
        if (dx, dy) not in cache:
            h, w = self.camera.height, self.camera.width
            uu, vv = np.meshgrid(np.arange(w, dtype=float) + dx, np.arange(h, dtype=float) + dy)
            px = np.stack([uu.ravel(), vv.ravel()], axis=1)
            cache[(dx, dy)] = self.model.rays_world(self.model.undistort_normalized(px))
        return cache[(dx, dy)]

    def render_checkerboard(
        self, R_plane: np.ndarray, origin: np.ndarray, inner_corners: tuple[int, int], square: float, **kwargs: Any
    ) -> np.ndarray:
        """A checkerboard with ``inner_corners`` = (cols, rows), its first inner corner at ``origin``
        and its axes along R_plane's columns, a one-square white margin around it."""
        cols, rows = inner_corners

        def pattern(a, b):
            i = np.floor(a / square)
            j = np.floor(b / square)
            inside = (i >= -1) & (i <= cols - 1) & (j >= -1) & (j <= rows - 1)
            margin = (i >= -2) & (i <= cols) & (j >= -2) & (j <= rows)
            dark = (i + j) % 2 == 0
            return np.where(inside, np.where(dark, 25.0, 225.0), np.where(margin, 225.0, np.nan))

        return self.render_plane_pattern(R_plane, origin, pattern, **kwargs)

    # ------------------------------------------------------------------ internals
    def _noise_bank(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        h, w = self.camera.height, self.camera.width
        pad = 64
        noise = np.round(rng.normal(0.0, self.config.noise_sigma, (h + pad, w + pad, 3)))
        pos = np.clip(noise, 0, 255).astype(np.uint8)
        neg = np.clip(-noise, 0, 255).astype(np.uint8)
        return pos, neg

    def _draw_clutter(self, rng: np.random.Generator) -> np.ndarray:
        h, w = self.camera.height, self.camera.width
        img = np.empty((h, w, 3), np.uint8)
        # a table-top gradient with vignetting, then random shapes
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        shade = 0.75 + 0.25 * (1.0 - ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / (0.5 * (w * w + h * h)))
        for ch, base in enumerate((120.0, 135.0, 140.0)):
            img[:, :, ch] = np.clip(base * shade, 0, 255).astype(np.uint8)
        if self.config.clutter:
            for _ in range(self.config.clutter_count):
                colour = tuple(int(v) for v in rng.integers(0, 256, 3))
                cx, cy = int(rng.integers(0, w)), int(rng.integers(0, h))
                if rng.random() < 0.5:
                    dx, dy = int(rng.integers(5, 40)), int(rng.integers(5, 40))
                    cv2.rectangle(img, (cx - dx, cy - dy), (cx + dx, cy + dy), colour, -1, cv2.LINE_AA)
                else:
                    cv2.line(
                        img,
                        (cx, cy),
                        (int(rng.integers(0, w)), int(rng.integers(0, h))),
                        colour,
                        int(rng.integers(1, 4)),
                        cv2.LINE_AA,
                    )
        for d in self.config.distractors:
            colour = tuple(int(v) for v in (d.bgr if d.bgr is not None else self.config.ball_bgr))
            centre = (int(round(d.centre_px[0] * _SCALE)), int(round(d.centre_px[1] * _SCALE)))
            axes = (int(round(d.radius_px * d.aspect * _SCALE)), int(round(d.radius_px * _SCALE)))
            cv2.ellipse(img, centre, axes, 0.0, 0.0, 360.0, colour, -1, cv2.LINE_AA, _SHIFT)
        return img

    def _plate_geometry(self) -> tuple[np.ndarray, list[int]]:
        """Plate-frame points of the plate outline, inset outline and grid lines (one array, so
        one projection call per redraw), and where each polyline starts."""
        half = self.camera.plate_size / 2.0
        steps = 24 if self.camera.has_distortion else 2
        t = np.linspace(0.0, 1.0, steps)[:, None]

        def seg(a0, b0, a1, b1):
            return np.hstack([a0 + (a1 - a0) * t, b0 + (b1 - b0) * t])

        def outline(e):
            return np.vstack([seg(e, e, -e, e), seg(-e, e, -e, -e), seg(-e, -e, e, -e), seg(e, -e, e, e)])

        inner = half - self.config.edge_width
        polys = [outline(half), outline(inner)]
        n_lines = int(math.floor(inner / self.config.grid_spacing))
        for k in range(-n_lines, n_lines + 1):
            c = k * self.config.grid_spacing
            polys.append(seg(c, -inner, c, inner))
            polys.append(seg(-inner, c, inner, c))
        splits = np.cumsum([len(p) for p in polys])[:-1].tolist()
        pts = np.vstack(polys)
        pts = np.hstack([pts, np.full((len(pts), 1), self.camera.plate_surface_offset)])
        return pts, splits

    def _background(self, theta_x: float, theta_y: float) -> np.ndarray:
        R = plate_rotation(theta_x, theta_y)
        if not hasattr(self, '_plate_pts'):
            self._plate_pts, self._plate_splits = self._plate_geometry()
        # the plate outline decides whether the cached background still fits (all of the plate's
        # lines are projected only for a redraw)
        key = self.model.project(self._plate_pts[: self._plate_splits[0]] @ R.T)
        if (
            self._bg is not None
            and self._bg_key is not None
            and key.shape == self._bg_key.shape
            and np.max(np.abs(key - self._bg_key)) <= self.config.background_tolerance_px
        ):
            return self._bg
        projected = self.model.project(self._plate_pts @ R.T)
        self.background_renders += 1
        img = self._clutter.copy()
        fixed = np.round(projected * _SCALE).astype(np.int32)
        polys = [fixed[a:b] for a, b in zip([0] + self._plate_splits, self._plate_splits + [len(fixed)], strict=True)]
        # plate shading: Lambert of the plate normal under the scene light
        lambert = max(0.0, float(R[:, 2] @ self._light_world))
        gain = self.config.ambient + self.config.diffuse * lambert
        edge = tuple(float(min(255.0, c * gain)) for c in self.config.edge_bgr)
        plate = tuple(float(min(255.0, c * gain)) for c in self.config.plate_bgr)
        grid = tuple(float(min(255.0, c * gain)) for c in self.config.grid_bgr)
        cv2.fillPoly(img, [polys[0]], edge, cv2.LINE_AA, _SHIFT)
        cv2.fillPoly(img, [polys[1]], plate, cv2.LINE_AA, _SHIFT)
        # texture lines without anti-aliasing: 7x cheaper, and nothing measures them
        cv2.polylines(img, polys[2:], False, grid, 1, cv2.LINE_8, _SHIFT)
        self._bg, self._bg_key = img, key
        return img

    def _draw_ball(self, frame: np.ndarray, q: tuple, qd: tuple) -> None:
        """Ray-cast the sphere in a region of interest.

        The silhouette (what the tracker measures) is exact for every sub-position of the
        exposure; the shading is evaluated once, at mid-exposure (its blur is invisible at the
        ~1 px the ball moves during an exposure). The few sub-positions are computed in floats
        (eq. 2 per sub-position; numpy's per-call cost was most of a frame's rendering).
        """
        cfg = self.config
        r = cfg.ball_radius
        n = int(cfg.blur_substeps) if (cfg.exposure_s > 0 and any(qd)) else 1
        x, y, tx, ty = q
        vx, vy, wx, wy = qd
        model = self.model
        cam = np.empty((n + 1, 3))  # sub-positions, then mid-exposure (for shading)
        u_lo = v_lo = math.inf
        u_hi = v_hi = -math.inf
        depth_min = math.inf
        for k in range(n + 1):
            s = ((k + 0.5) / n - 0.5) * cfg.exposure_s if k < n else 0.0
            plane = PlatePlane(
                model.centre_floats, model.R_cw_rows, tx + wx * s, ty + wy * s, self.camera.plate_surface_offset, r
            )
            X, Y, Z = model.camera_point(*plane.centre_world(x + vx * s, y + vy * s))
            if Z <= 2 * r:
                return
            u, v = model.normalized_point_to_pixel(X / Z, Y / Z)
            cam[k] = X, Y, Z
            u_lo, u_hi, v_lo, v_hi = min(u_lo, u), max(u_hi, u), min(v_lo, v), max(v_hi, v)
            depth_min = min(depth_min, Z)
        rad_px = self._focal * r / depth_min * 1.08 + 2.0
        H, W = self.camera.height, self.camera.width
        u0 = max(int(math.floor(u_lo - rad_px)), 0)
        u1 = min(int(math.ceil(u_hi + rad_px)) + 1, W)
        v0 = max(int(math.floor(v_lo - rad_px)), 0)
        v1 = min(int(math.ceil(v_hi + rad_px)) + 1, H)
        if u0 >= u1 or v0 >= v1:
            return
        roi = frame[v0:v1, u0:u1]
        args = (
            roi,
            self._rays[v0:v1, u0:u1],
            cam,
            r,
            self._focal,
            self._light_cam,
            self._ball_bgr,
            cfg.ambient,
            cfg.diffuse,
            255.0 * cfg.specular,
            cfg.shininess,
        )
        if self.use_numba and _ball_kernel_numba is not None:
            _ball_kernel_numba(*args)
        else:
            _ball_kernel(*args)


def _ball_kernel(roi, rays, cam, r, focal, light, bgr, ambient, diffuse, specular, shininess):
    """Composite the ray-cast ball into ``roi`` (in place). ``cam``: (n+1, 3) sphere centres in the
    camera frame, the first n the exposure's sub-positions, the last mid-exposure (for shading)."""
    n = cam.shape[0] - 1
    rays = rays.reshape(-1, 2).astype(np.float64)
    m = len(rays)
    d = np.empty((m, 3))
    d[:, :2] = rays
    d[:, 2] = 1.0
    dd = np.einsum('ij,ij->i', d, d)  # (m,)
    cd = cam @ d.T  # (n+1, m)
    cc = np.einsum('ij,ij->i', cam, cam)[:, None]  # (n+1, 1)
    dist = np.sqrt(np.maximum(cc - cd * cd / dd, 0.0))  # ray-to-centre distance
    # analytic anti-aliasing: signed distance to the limb in pixels
    coverage = np.clip(0.5 + (r - dist) * (focal / np.sqrt(cc)), 0.0, 1.0)
    alpha = coverage[:n].mean(axis=0)  # (m,)
    # shading at mid-exposure: first hit of the ray with the sphere
    c0, cd0, cc0 = cam[n], cd[n], float(cc[n, 0])
    t_hit = (cd0 - np.sqrt(np.maximum(cd0 * cd0 - dd * (cc0 - r * r), 0.0))) / dd
    P = t_hit[:, None] * d
    normal = (P - c0) / r
    lambert = np.clip(normal @ light, 0.0, None)
    half_vec = light - P / np.sqrt(np.einsum('ij,ij->i', P, P))[:, None]
    half_vec /= np.sqrt(np.einsum('ij,ij->i', half_vec, half_vec))[:, None]
    spec = np.clip(np.einsum('ij,ij->i', normal, half_vec), 0.0, None) ** shininess
    gain = (ambient + diffuse * lambert) * alpha
    base = roi.reshape(-1, 3).astype(np.float64)
    out = base * (1.0 - alpha)[:, None] + gain[:, None] * bgr + (specular * spec * alpha)[:, None]
    roi[...] = np.clip(out + 0.5, 0, 255).reshape(roi.shape).astype(np.uint8)


def _ball_kernel_loops(roi, rays, cam, r, focal, light, bgr, ambient, diffuse, specular, shininess):
    """The same as ``_ball_kernel`` as explicit loops, for numba (about 20x faster; rounding
    may differ from it by 1 DN)."""
    n = cam.shape[0] - 1
    h, w = roi.shape[0], roi.shape[1]
    inv_depth = np.empty(n + 1)
    cc = np.empty(n + 1)
    for k in range(n + 1):
        cc[k] = cam[k, 0] ** 2 + cam[k, 1] ** 2 + cam[k, 2] ** 2
        inv_depth[k] = focal / math.sqrt(cc[k])
    for i in range(h):
        for j in range(w):
            dx = float(rays[i, j, 0])
            dy = float(rays[i, j, 1])
            dd = dx * dx + dy * dy + 1.0
            inv_dd = 1.0 / dd  # one division per pixel, not one per sub-position
            alpha = 0.0
            for k in range(n):
                cd = cam[k, 0] * dx + cam[k, 1] * dy + cam[k, 2]
                dist = math.sqrt(max(cc[k] - cd * cd * inv_dd, 0.0))
                alpha += min(max(0.5 + (r - dist) * inv_depth[k], 0.0), 1.0)
            alpha /= n
            if alpha <= 0.0:
                continue
            cd = cam[n, 0] * dx + cam[n, 1] * dy + cam[n, 2]
            t_hit = (cd - math.sqrt(max(cd * cd - dd * (cc[n] - r * r), 0.0))) * inv_dd
            px, py, pz = t_hit * dx, t_hit * dy, t_hit
            nx, ny, nz = (px - cam[n, 0]) / r, (py - cam[n, 1]) / r, (pz - cam[n, 2]) / r
            lambert = max(nx * light[0] + ny * light[1] + nz * light[2], 0.0)
            pn = math.sqrt(px * px + py * py + pz * pz)
            hx, hy, hz = light[0] - px / pn, light[1] - py / pn, light[2] - pz / pn
            hn = math.sqrt(hx * hx + hy * hy + hz * hz)
            spec = max((nx * hx + ny * hy + nz * hz) / hn, 0.0) ** shininess
            gain = (ambient + diffuse * lambert) * alpha
            for ch in range(3):
                value = roi[i, j, ch] * (1.0 - alpha) + gain * bgr[ch] + specular * spec * alpha
                roi[i, j, ch] = min(max(value + 0.5, 0.0), 255.0)


_ball_kernel_numba: Any  # the compiled kernel, or None: numba is in the project environment; the
# numpy kernel is the fallback and the reference
try:
    import numba as _numba

    _ball_kernel_numba = _numba.njit(cache=True, nogil=True)(_ball_kernel_loops)
except Exception:  # pragma: no cover - numba missing or broken
    _ball_kernel_numba = None


def _state(values: Sequence[float] | None, name: str) -> tuple[float, float, float, float]:
    state: tuple[float, ...] | None = None
    try:
        if values is not None and not (isinstance(values, np.ndarray) and values.shape != (4,)):
            state = tuple(float(v) for v in values)
    except TypeError:
        state = None
    if state is None or len(state) != 4:
        raise ValueError(f'{name} must be [x, y, theta_x, theta_y] (4 values), got {values!r}')
    if not all(math.isfinite(v) for v in state):
        raise ValueError(f'{name} must be finite, got {list(state)}')
    return state[0], state[1], state[2], state[3]
