"""Ball detection in a BGR image: colour segmentation, blob shape/size gating, sub-pixel centroid.

The ball is segmented in HSV (hue window, saturation and value floors: the hue and saturation of
a matte coloured sphere stay put across its shading, unlike its brightness), small holes (the
specular highlight) are closed, and every 8-connected blob is scored by size against the
expected silhouette area, by fill ratio (area / bounding box, pi/4 for a disc) and by aspect
ratio. The centre is the blob's area centroid: for a disc of radius ~9 px its quantisation error
is ~0.03 px (sqrt(perimeter)/area); on an exposure-blurred ball it is the mean of the
sub-positions, i.e. the mid-exposure position.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


class ImageFormatError(ValueError):
    """The image is not what the tracker was configured for (size, channels, dtype)."""


def check_image(image: object, width: int, height: int) -> np.ndarray:
    """An (height, width, 3) uint8 BGR array, or a clear ImageFormatError."""
    if not isinstance(image, np.ndarray):
        raise ImageFormatError(f'image must be a numpy array, got {type(image).__name__}')
    if image.dtype != np.uint8:
        raise ImageFormatError(f'image must be uint8 (bgr8), got dtype {image.dtype}')
    if image.ndim != 3 or image.shape[2] != 3:
        raise ImageFormatError(f'image must be 3-channel BGR (H, W, 3), got shape {image.shape}')
    if image.shape[:2] != (height, width):
        raise ImageFormatError(f'image is {image.shape[1]}x{image.shape[0]}, the camera model is {width}x{height}')
    return image


@dataclass(frozen=True)
class DetectorConfig:
    """Segmentation thresholds (OpenCV HSV: H in [0, 180), S and V in [0, 255]) and blob gates."""

    hue_low: int = 3  # hue window; hue_low > hue_high wraps through 0 (red balls)
    hue_high: int = 22
    saturation_min: int = 60
    value_min: int = 45
    close_kernel: int = 3  # px, morphological closing (fills the highlight); 0 disables
    area_ratio_min: float = 0.35  # blob area / expected silhouette area
    area_ratio_max: float = 2.5
    fill_min: float = 0.55  # area / bounding-box area (disc: pi/4 = 0.785)
    aspect_max: float = 2.2  # bounding-box long / short side (blur elongates)

    def __post_init__(self) -> None:
        for name in ('hue_low', 'hue_high'):
            if not 0 <= int(getattr(self, name)) < 180:
                raise ValueError(f'{name} must be in [0, 180)')
        for name in ('saturation_min', 'value_min'):
            if not 0 <= int(getattr(self, name)) <= 255:
                raise ValueError(f'{name} must be in [0, 255]')
        if not 0 < self.area_ratio_min < self.area_ratio_max:
            raise ValueError('need 0 < area_ratio_min < area_ratio_max')
        if not 0 < self.fill_min <= 1 or self.aspect_max < 1:
            raise ValueError('need 0 < fill_min <= 1 and aspect_max >= 1')
        if int(self.close_kernel) < 0:
            raise ValueError('close_kernel must be >= 0')


@dataclass(frozen=True)
class Blob:
    u: float  # sub-pixel centroid, full-image pixel coordinates
    v: float
    area: float  # px
    fill: float
    aspect: float
    score: float  # lower is better


class BallDetector:
    """``detect(image, expected_radius_px, roi=None, prediction=None) -> [Blob, ...]`` best first."""

    def __init__(self, config: DetectorConfig | None = None) -> None:
        self.config = config if config is not None else DetectorConfig()
        c = self.config
        self._kernel = (
            cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (c.close_kernel, c.close_kernel))
            if c.close_kernel > 1
            else None
        )
        if c.hue_low <= c.hue_high:
            hsv_ranges = [((c.hue_low, c.saturation_min, c.value_min), (c.hue_high, 255, 255))]
        else:
            hsv_ranges = [
                ((c.hue_low, c.saturation_min, c.value_min), (179, 255, 255)),
                ((0, c.saturation_min, c.value_min), (c.hue_high, 255, 255)),
            ]
        self._ranges = [(np.array(lo, np.uint8), np.array(hi, np.uint8)) for lo, hi in hsv_ranges]

    def mask(self, bgr: np.ndarray) -> np.ndarray:
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
        mask = cv2.inRange(hsv, *self._ranges[0])
        for lo, hi in self._ranges[1:]:
            mask = cv2.bitwise_or(mask, cv2.inRange(hsv, lo, hi))
        if self._kernel is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, self._kernel)
        return mask

    def detect(
        self,
        image: np.ndarray,
        expected_radius_px: float,
        roi: tuple[int, int, int, int] | None = None,
        prediction: tuple[float, float] | None = None,
    ) -> list[Blob]:
        """Ball candidates in ``roi`` = (u0, v0, u1, v1) (half-open; None: the full frame)."""
        if not (math.isfinite(expected_radius_px) and expected_radius_px > 0):
            raise ValueError(f'expected_radius_px must be > 0, got {expected_radius_px!r}')
        h, w = image.shape[:2]
        u0, v0, u1, v1 = (0, 0, w, h) if roi is None else roi
        u0, v0, u1, v1 = max(0, int(u0)), max(0, int(v0)), min(w, int(u1)), min(h, int(v1))
        if u1 - u0 < 3 or v1 - v0 < 3:
            return []
        mask = self.mask(image[v0:v1, u0:u1])
        count, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
        c = self.config
        expected_area = math.pi * expected_radius_px**2
        blobs = []
        for k in range(1, count):
            bw, bh, area = int(stats[k, 2]), int(stats[k, 3]), float(stats[k, 4])
            ratio = area / expected_area
            if not c.area_ratio_min <= ratio <= c.area_ratio_max:
                continue
            # a blob cut by the ROI border or the image border has a biased centroid
            x0, y0 = int(stats[k, 0]), int(stats[k, 1])
            touches = (
                (x0 == 0 and u0 > 0)
                or (y0 == 0 and v0 > 0)
                or (x0 + bw == u1 - u0 and u1 < w)
                or (y0 + bh == v1 - v0 and v1 < h)
            )
            fill = area / float(bw * bh)
            aspect = max(bw, bh) / float(min(bw, bh))
            if fill < c.fill_min or aspect > c.aspect_max:
                continue
            u, v = float(centroids[k, 0]) + u0, float(centroids[k, 1]) + v0
            score = abs(math.log(ratio)) + abs(fill - math.pi / 4) + (aspect - 1.0) + (1.0 if touches else 0.0)
            if prediction is not None:
                score += math.hypot(u - prediction[0], v - prediction[1]) / (4.0 * expected_radius_px)
            blobs.append(Blob(u, v, area, fill, aspect, score))
        blobs.sort(key=lambda b: b.score)
        return blobs


_CHANNELS = {'bgr8': 3, 'rgb8': 3, 'bgra8': 4, 'rgba8': 4}


def decode_image(
    encoding: str,
    height: int,
    width: int,
    step: int,
    data: bytes | bytearray | memoryview,
    expect_width: int,
    expect_height: int,
) -> np.ndarray:
    """A sensor_msgs/Image's fields -> (H, W, 3) uint8 BGR, or a clear ImageFormatError.

    Accepts bgr8/rgb8 (and bgra8/rgba8, alpha dropped); row padding (step > width * channels) is
    handled. The colour segmentation needs colour: mono and Bayer encodings are refused.
    """
    channels = _CHANNELS.get(encoding)
    if channels is None:
        raise ImageFormatError(
            f'unsupported image encoding {encoding!r}; expected one of {", ".join(sorted(_CHANNELS))}'
        )
    if (width, height) != (expect_width, expect_height):
        raise ImageFormatError(f'image is {width}x{height}, the camera model is {expect_width}x{expect_height}')
    if step < width * channels or len(data) < step * height:
        raise ImageFormatError(f'image data too short: step {step}, {len(data)} bytes for {width}x{height} {encoding}')
    rows = np.frombuffer(data, dtype=np.uint8, count=step * height).reshape(height, step)
    img = rows[:, : width * channels].reshape(height, width, channels)
    if encoding == 'bgr8':
        return np.ascontiguousarray(img)
    code = {'rgb8': cv2.COLOR_RGB2BGR, 'bgra8': cv2.COLOR_BGRA2BGR, 'rgba8': cv2.COLOR_RGBA2BGR}[encoding]
    return cv2.cvtColor(img, code)
