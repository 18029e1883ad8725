"""Camera maths shared by the simulator, calibration and fusion: lens models, brightness, sRGB, rotations.

Lens models are OpenCV's, so K and D from `cv2.calibrateCamera` / `cv2.fisheye.calibrate` (and ROS
`camera_info`) mean the same here:
- `pinhole`: radial k1, k2, k3 (and k4..k6 as a rational model), tangential p1, p2; D in OpenCV order
  (k1, k2, p1, p2[, k3[, k4, k5, k6]]);
- `fisheye`: equidistant with θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸), D = (k1, k2, k3, k4).
Pixel (u, v) is the centre of column u, row v (OpenCV's convention: integer = centre).

The inverse (`undistort`) finishes with Newton steps on the forward model, because OpenCV's fixed-point
iteration leaves visible error in the corners of wide lenses: the simulator's rays must reproject onto
their own pixel centres, or every calibration test measures the simulator's error instead of ours.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

LENS_MODELS = ("pinhole", "fisheye")
PINHOLE_D_LENGTHS = (4, 5, 8)
FISHEYE_D_LENGTH = 4


# ------------------------------------------------------------------------------------------ lens models


def _pinhole_coefficients(d: np.ndarray) -> tuple[float, ...]:
    """(k1, k2, p1, p2, k3, k4, k5, k6) from an OpenCV pinhole D of length 4, 5 or 8."""
    c = np.zeros(8)
    d = np.asarray(d, np.float64).ravel()
    c[: min(len(d), 8)] = d[:8]
    return tuple(float(v) for v in c)


def distort(xy: np.ndarray, d: np.ndarray, model: str = "pinhole") -> np.ndarray:
    """Normalised undistorted (N, 2) (x/z, y/z) → normalised distorted (N, 2)."""
    if model == "fisheye":
        return _fisheye_distort(xy, d)
    k1, k2, p1, p2, k3, k4, k5, k6 = _pinhole_coefficients(d)
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3
    if k4 or k5 or k6:
        radial = radial / (1 + k4 * r2 + k5 * r2 * r2 + k6 * r2 ** 3)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], 1)


def _fisheye_theta_d(theta: np.ndarray, d: np.ndarray) -> np.ndarray:
    k1, k2, k3, k4 = (float(v) for v in np.asarray(d, np.float64).ravel()[:4])
    t2 = theta * theta
    return theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))


def _fisheye_distort(xy: np.ndarray, d: np.ndarray) -> np.ndarray:
    r = np.hypot(xy[:, 0], xy[:, 1])
    theta = np.arctan(r)
    scale = np.where(r > 1e-12, _fisheye_theta_d(theta, d) / np.maximum(r, 1e-12), 1.0)
    return xy * scale[:, None]


def to_pixels(xy_distorted: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Normalised distorted coordinates (N, 2) → pixels (N, 2) through K (with its skew term)."""
    return np.stack([k[0, 0] * xy_distorted[:, 0] + k[0, 1] * xy_distorted[:, 1] + k[0, 2],
                     k[1, 1] * xy_distorted[:, 1] + k[1, 2]], 1)


def project(points_cam: np.ndarray, k: np.ndarray, d: np.ndarray, model: str = "pinhole") -> np.ndarray:
    """Camera-frame points (N, 3), z > 0 → pixels (N, 2); the same maths as cv2.projectPoints (pinhole)
    and cv2.fisheye.projectPoints (fisheye)."""
    xy = points_cam[:, :2] / points_cam[:, 2:3]
    return to_pixels(distort(xy, d, model), k)


def _normalised_distorted(pixels: np.ndarray, k: np.ndarray) -> np.ndarray:
    fy = k[1, 1]
    return np.stack([(pixels[:, 0] - k[0, 2] - k[0, 1] * (pixels[:, 1] - k[1, 2]) / fy) / k[0, 0],
                     (pixels[:, 1] - k[1, 2]) / fy], 1)


KERNEL_MIN_POINTS = 4096  # "auto": fewer points than this are not worth importing numba for


def undistort(pixels: np.ndarray, k: np.ndarray, d: np.ndarray, model: str = "pinhole",
              newton_steps: int = 4, backend: str = "auto") -> np.ndarray:
    """Pixels (N, 2) → normalised undistorted coordinates (N, 2) with project(undistort(p)) == p. Pinhole
    inputs go through `camera_kernels.undistort_pinhole` with `backend="numba"`, and with "auto" from
    `KERNEL_MIN_POINTS` up (a caller that has numba loaded anyway asks for it: 160 corners take 0.04 ms
    against 0.6); `backend="numpy"` is its reference."""
    pixels = np.asarray(pixels, np.float64).reshape(-1, 2)
    if model == "fisheye":
        return _fisheye_undistort(pixels, k, d)
    if backend == "numba" or (backend == "auto" and len(pixels) >= KERNEL_MIN_POINTS):
        from .camera_kernels import undistort_pinhole

        out = np.empty_like(pixels)
        undistort_pinhole(np.ascontiguousarray(_normalised_distorted(pixels, k)),
                          np.array(_pinhole_coefficients(d)), newton_steps, out)
        return out
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    xy = cv2.undistortPoints(pixels.reshape(-1, 1, 2), k, d, None, None, None, crit).reshape(-1, 2)
    target = _normalised_distorted(pixels, k)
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


def _fisheye_undistort(pixels: np.ndarray, k: np.ndarray, d: np.ndarray, steps: int = 12) -> np.ndarray:
    """Invert θ_d(θ) by Newton on θ (the model is radial, so one unknown per point)."""
    xd = _normalised_distorted(pixels, k)
    theta_d = np.hypot(xd[:, 0], xd[:, 1])
    k1, k2, k3, k4 = (float(v) for v in np.asarray(d, np.float64).ravel()[:4])
    theta = np.clip(theta_d, 0.0, np.pi / 2 - 1e-6)
    for _ in range(steps):
        t2 = theta * theta
        f = _fisheye_theta_d(theta, d) - theta_d
        df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        theta = np.clip(theta - f / np.where(np.abs(df) < 1e-12, 1e-12, df), 0.0, np.pi / 2 - 1e-6)
    scale = np.where(theta_d > 1e-12, np.tan(theta) / np.maximum(theta_d, 1e-12), 1.0)
    return xd * scale[:, None]


def max_valid_radius(d: np.ndarray, model: str = "pinhole", limit: float = 10.0) -> float:
    """Largest normalised radius r = |(x/z, y/z)| up to which the radial distortion is monotonic.

    Beyond it the polynomial folds back and a point far outside the field of view lands in the middle of
    the image; anything projected must be culled at this radius (tangential terms are ignored: they are
    small against the radial ones wherever a lens is usable)."""
    return _max_valid_radius(np.asarray(d, np.float64).ravel().tobytes(), model, float(limit))


@lru_cache(maxsize=256)
def _max_valid_radius(d_bytes: bytes, model: str, limit: float) -> float:
    """`max_valid_radius` once per lens (alignment asks it for every candidate T)."""
    d = np.frombuffer(d_bytes, np.float64)
    r = np.linspace(0.0, limit, 20001)[1:]
    if model == "fisheye":
        theta = np.arctan(r)
        rd = _fisheye_theta_d(theta, d)
    else:
        k1, k2, _p1, _p2, k3, k4, k5, k6 = _pinhole_coefficients(d)
        r2 = r * r
        rd = r * (1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3) / (1 + k4 * r2 + k5 * r2 * r2 + k6 * r2 ** 3)
    falling = np.flatnonzero(np.diff(rd) <= 0)
    return float(r[falling[0]]) if falling.size else float(limit)


def pixel_rays(width: int, height: int, k: np.ndarray, d: np.ndarray, subpixel: tuple[float, float] = (0.0, 0.0),
               model: str = "pinhole") -> np.ndarray:
    """Unit ray (H, W, 3) float32 in the camera frame through each pixel centre (+ a sub-pixel shift)."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64) + subpixel[0],
                       np.arange(height, dtype=np.float64) + subpixel[1])
    xy = undistort(np.stack([u.ravel(), v.ravel()], 1), k, d, model)
    rays = np.concatenate([xy, np.ones((len(xy), 1))], 1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    return rays.reshape(height, width, 3).astype(np.float32)


def field_of_view_deg(k: np.ndarray, d: np.ndarray, width: int, height: int, model: str = "pinhole"
                      ) -> tuple[float, float]:
    """Horizontal and vertical field of view through the distortion, edge to edge at the centre lines."""
    pts = np.array([[-0.5, k[1, 2]], [width - 0.5, k[1, 2]], [k[0, 2], -0.5], [k[0, 2], height - 0.5]])
    und = undistort(pts, k, d, model)
    h = np.degrees(np.arctan(-und[0, 0]) + np.arctan(und[1, 0]))
    v = np.degrees(np.arctan(-und[2, 1]) + np.arctan(und[3, 1]))
    return float(h), float(v)


# ------------------------------------------------------------------------------------ brightness, sRGB


def rescaled_pixels(coords: np.ndarray, scale: float) -> np.ndarray:
    """Pixel coordinates in an image `scale` times the size (a frame decoded at half size, the odometry's
    tracking resolution): pixel centres stay on pixel centres."""
    return (coords + 0.5) * scale - 0.5


def brightness(image: np.ndarray) -> float:
    """Mean brightness on a 0..1 scale (all channels), the figure the dark threshold is compared with.
    OpenCV's per-channel means for 8-bit images of up to four channels (8× numpy's mean: the replay asks
    for it several times per frame), numpy's mean otherwise; the same figure either way."""
    img = np.asarray(image)
    channels = 1 if img.ndim == 2 else (img.shape[2] if img.ndim == 3 else 0)
    if img.dtype == np.uint8 and 1 <= channels <= 4 and img.size:
        return sum(cv2.mean(img)[:channels]) / channels / 255.0
    return float(np.mean(img)) / 255.0


def grey_image(image: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """An image in grey (OpenCV's BGR weights; a grey image as it is), reduced by `scale` with area
    interpolation: what the odometry tracks corners in."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    if scale != 1.0:
        grey = cv2.resize(grey, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return grey


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear 0..1 → sRGB-encoded 0..1 (what an ideal camera outputs)."""
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


LUMA = np.array([0.2126, 0.7152, 0.0722])  # linear sRGB (BT.709 primaries) → luminance Y


def srgb_decode(encoded: np.ndarray) -> np.ndarray:
    """sRGB-encoded 0..1 → linear 0..1."""
    x = np.clip(encoded, 0.0, 1.0)
    return np.where(x <= 0.04045, x / 12.92, np.power((x + 0.055) / 1.055, 2.4))


# ------------------------------------------------------------------------------------------- rotations


def rotation(axis_angle: np.ndarray) -> np.ndarray:
    """Rodrigues: axis * angle (rad) → 3×3 rotation."""
    return cv2.Rodrigues(np.asarray(axis_angle, np.float64).reshape(3, 1))[0]


def is_rotation(r: np.ndarray, tol: float = 1e-5) -> bool:
    """Orthonormal with determinant +1 (a reflection is not a rotation), to the precision rig files and
    published calibrations print (six significant digits)."""
    r = np.asarray(r, np.float64)
    return bool(np.abs(r @ r.T - np.eye(3)).max() <= tol and abs(np.linalg.det(r) - 1.0) <= tol)


def rotation_angle_deg(r: np.ndarray) -> float:
    """Angle of a rotation matrix, degrees (0 for identity)."""
    return float(np.degrees(np.arccos(np.clip((np.trace(np.asarray(r)[:3, :3]) - 1) / 2, -1.0, 1.0))))


def transform_error(t_estimate: np.ndarray, t_true: np.ndarray) -> tuple[float, float]:
    """(translation error m, rotation error deg) between two 4×4 rigid transforms of the same kind."""
    delta = np.asarray(t_estimate) @ np.linalg.inv(np.asarray(t_true))
    return float(np.linalg.norm(delta[:3, 3])), rotation_angle_deg(delta[:3, :3])
