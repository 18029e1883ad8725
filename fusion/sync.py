"""Synchronisation (DESIGN.md §5): which camera frame, if any, colours each LiDAR rotation.

Blur score. The paper's rule, variance of the Laplacian below 150, rejects every 0.5 lx frame: at high gain
the Laplacian measures sensor noise, not edges, and a dark frame has little contrast to begin with. The
score here is computed on the half-resolution decode (`IMREAD_REDUCED_GRAYSCALE_2`: a quarter of the
pixels, and JPEG's DCT scaling does the averaging), lightly smoothed (σ = 1 px) so that pixel noise does not
count as detail, and divided by the variance of the frame's low-pass image, so that a dark frame of a scene
scores what a bright frame of it does. `BLUR_SCALE` puts sharp frames of the simulated corridors at 240–270
in LIGHT and 480–560 in DARK (what noise leaves after the smoothing still counts a little), above the paper's
150. Because the absolute level still depends on the scene, a frame is also blurred when it scores below
`RELATIVE_BLUR` of the best frame its camera delivered in the last `HISTORY_S` seconds: motion blur comes
and goes, the scene changes slowly.

The level also depends on the camera: a webcam's ISP smooths before it sharpens and its JPEG drops fine
detail, so the simulated field webcams' sharp, still frames score 70–95 (the ideal cameras' 240–270), and
the threshold alone would reject every one of them. So a frame below the threshold still passes when it
scores at least `CAMERA_LEVEL` of the best frame its camera has delivered so far (the recording's start is
usually the rig at rest): a camera is judged against its own sharp frames, and one whose frames all
score alike (a still rig) keeps them.

Motion blur needs motion: while the odometry says the rig turns and moves too little for a frame's exposure
to smear the image by `STILL_BLUR_PX` (`expected_blur_px`, with the nearest surface at `NEAR_SURFACE_M`),
frames are taken without scoring.

Per rotation and camera: the sharp frame nearest the moment the LiDAR swept across that camera's view,
if within the sync window (16 ms by default).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from calib.rig import CameraConfig
from calib.types import Scan

BLUR_SCALE = 4000.0
RELATIVE_BLUR = 0.8
HISTORY_S = 2.0
CAMERA_LEVEL = 0.6
STILL_BLUR_PX = 1.0
NEAR_SURFACE_M = 0.5


def _grey_half(image_or_jpeg: bytes | np.ndarray, scale: float = 1.0) -> np.ndarray:
    if isinstance(image_or_jpeg, (bytes, bytearray, memoryview)):
        grey = cv2.imdecode(np.frombuffer(image_or_jpeg, np.uint8), cv2.IMREAD_REDUCED_GRAYSCALE_2)
        if grey is None:
            raise ValueError("not a decodable image")
        return grey.astype(np.float32)
    img = np.asarray(image_or_jpeg)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    size = (int(img.shape[1] * 0.5 / scale), int(img.shape[0] * 0.5 / scale))
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA).astype(np.float32)


def blur_score(image_or_jpeg: bytes | np.ndarray, scale: float = 1.0) -> float:
    """Sharpness of a frame (JPEG bytes or a BGR/grey image), independent of its brightness; higher = sharper.
    `scale`: an image's size as a share of the frame's (0.5: decoded at half size, scored as it is)."""
    half = _grey_half(image_or_jpeg, scale)
    smooth = cv2.GaussianBlur(half, (0, 0), 1.0)
    detail = float(cv2.Laplacian(smooth, cv2.CV_32F).var())
    contrast = float(cv2.GaussianBlur(smooth, (0, 0), 2.0).var())
    return BLUR_SCALE * detail / max(contrast, 1e-6)


class BlurFilter:
    """Sharp or blurred, frame by frame for one camera: below both the threshold and the camera's own level
    (`CAMERA_LEVEL` of its best frame so far), or well below its recent best (see the module docstring)."""

    def __init__(self, threshold: float, relative: float = RELATIVE_BLUR, history_s: float = HISTORY_S,
                 camera_level: float = CAMERA_LEVEL) -> None:
        self.threshold, self.relative, self.history_s = threshold, relative, history_s
        self.camera_level = camera_level
        self._recent: deque[tuple[float, float]] = deque()
        self._best = 0.0  # the camera's sharpest frame so far

    def sharp(self, stamp: float, score: float) -> bool:
        while self._recent and self._recent[0][0] < stamp - self.history_s:
            self._recent.popleft()
        best = max((s for _, s in self._recent), default=score)
        self._recent.append((stamp, score))
        self._best = max(self._best, score)
        level = min(self.threshold, self.camera_level * self._best)
        return score >= level and score >= self.relative * max(best, score)


def expected_blur_px(angular_rad_s: float, speed_m_s: float, exposure_s: float, focal_px: float,
                     near_m: float = NEAR_SURFACE_M) -> float:
    """How far (px) the image of a surface `near_m` away moves during one exposure at this motion."""
    return exposure_s * focal_px * (angular_rad_s + speed_m_s / near_m)


@dataclass(frozen=True)
class Candidate:
    """A frame that could colour a rotation: its camera, capture time and blur verdict."""

    camera: str
    stamp: float
    sharp: bool
    key: object = None  # whatever the caller needs to fetch the frame (an index, the JPEG)


def sweep_time(scan: Scan, camera: CameraConfig, half_width_deg: float = 5.0) -> float:
    """When the LiDAR's beams swept across the camera's optical axis during this rotation (s): the median
    time of the points within a few degrees of the axis's azimuth, else the rotation's middle."""
    if len(scan) == 0:
        return scan.stamp
    fwd = np.asarray(camera.T_lidar_cam)[:3, 2]
    axis_cdeg = np.float32(math.degrees(math.atan2(-fwd[1], fwd[0])) % 360.0 * 100.0)  # the sensor's clockwise azimuth
    off = np.abs(scan.azimuth.astype(np.float32) - axis_cdeg)  # float32: a rotation's 30k points in 0.04 ms
    half = np.float32(half_width_deg * 100.0)
    near = (off <= half) | (off >= np.float32(36000.0) - half)  # either side of 0°
    return float(np.median(scan.time[near])) if near.any() else float(0.5 * (scan.time[0] + scan.time[-1]))


def nearest_sharp(candidates: list[Candidate], t: float, window_s: float) -> Candidate | None:
    """The sharp candidate nearest `t` within ±window_s; a blurred one never, even if nearer."""
    best, best_dt = None, window_s
    for c in candidates:
        dt = abs(c.stamp - t)
        if c.sharp and dt <= best_dt:
            best, best_dt = c, dt
    return best
