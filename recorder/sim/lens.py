"""OpenCV pinhole lens model (k1, k2, p1, p2, k3), forward and inverse, to sub-micro-pixel accuracy.

The inverse starts from `cv2.undistortPoints` and finishes with Newton steps on the forward model, because
OpenCV's fixed-point iteration leaves visible error in the corners of wide lenses; the simulator's rays
must reproject onto their own pixel centres or every calibration test measures the simulator's error.
"""

from __future__ import annotations

import cv2
import numpy as np


def distort(xy: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Normalised undistorted (N, 2) → normalised distorted (N, 2)."""
    k1, k2, p1, p2, k3 = (float(v) for v in np.asarray(d, np.float64)[:5])
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], 1)


def project(points_cam: np.ndarray, k: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Camera-frame points (N, 3), z > 0 → pixels (N, 2); the same maths as cv2.projectPoints."""
    xy = points_cam[:, :2] / points_cam[:, 2:3]
    xd = distort(xy, d)
    return np.stack([k[0, 0] * xd[:, 0] + k[0, 1] * xd[:, 1] + k[0, 2], k[1, 1] * xd[:, 1] + k[1, 2]], 1)


def undistort(pixels: np.ndarray, k: np.ndarray, d: np.ndarray, newton_steps: int = 4) -> np.ndarray:
    """Pixels (N, 2) → normalised undistorted coordinates (N, 2) with project(undistort(p)) == p."""
    pixels = np.asarray(pixels, np.float64).reshape(-1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    xy = cv2.undistortPoints(pixels.reshape(-1, 1, 2), k, d, None, None, None, crit).reshape(-1, 2)
    fy = k[1, 1]
    target = np.stack([(pixels[:, 0] - k[0, 2] - k[0, 1] * (pixels[:, 1] - k[1, 2]) / fy) / k[0, 0],
                       (pixels[:, 1] - k[1, 2]) / fy], 1)
    h = 1e-7
    for _ in range(newton_steps):
        f = distort(xy, d) - target
        jx = (distort(xy + [h, 0], d) - distort(xy - [h, 0], d)) / (2 * h)
        jy = (distort(xy + [0, h], d) - distort(xy - [0, h], d)) / (2 * h)
        det = jx[:, 0] * jy[:, 1] - jy[:, 0] * jx[:, 1]
        dx = (f[:, 0] * jy[:, 1] - f[:, 1] * jy[:, 0]) / det
        dy = (jx[:, 0] * f[:, 1] - jx[:, 1] * f[:, 0]) / det
        xy = xy - np.stack([dx, dy], 1)
    return xy


def pixel_rays(width: int, height: int, k: np.ndarray, d: np.ndarray, subpixel: tuple[float, float] = (0.0, 0.0)
               ) -> np.ndarray:
    """Unit ray (H, W, 3) float32 in the camera frame through each pixel centre (+ a sub-pixel shift).

    Pixel (u, v) is the centre of column u, row v: OpenCV's convention (integer = centre)."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64) + subpixel[0],
                       np.arange(height, dtype=np.float64) + subpixel[1])
    xy = undistort(np.stack([u.ravel(), v.ravel()], 1), k, d)
    rays = np.concatenate([xy, np.ones((len(xy), 1))], 1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    return rays.reshape(height, width, 3).astype(np.float32)
