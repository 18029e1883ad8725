"""Calibration captures through a simulated camera: checkerboard sequences and a 24-patch colour chart.

Targets are planes intersected analytically with the camera's exact lens rays, supersampled 2×2 so edges
are anti-aliased as optics would, then exposed through the same sensor and response as the recordings.
Each capture writes PNGs (lossless, so intrinsic calibration is measured, not JPEG) and a YAML with the
truth: intrinsics, board poses and corner pixels, or patch pixels, reference values and true correction.
A field profile's camera is a webcam: its captures go through its whole chain once its exposure and white
balance have settled (`UvcCamera.still_frame`: crosstalk, fixed-pattern noise, ISP, JPEG), as a user's would;
the chart's "true correction" is then its colour response's alone (crosstalk and white balance are not in it).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from calib.camera import pixel_rays, project, rotation, srgb_decode, undistort
from calib.chart import CHART_COLS, CHART_ROWS, chart_patches, reference_srgb
from calib.rig import CameraConfig

from . import textures
from .camera import CameraSim
from .rig import CameraTruth, dump_yaml
from .scene import build_scene

BOARD_SQUARES = (10, 7)
BOARD_SQUARE_M = 0.040
_SUB = ((-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25))


def _sub_rays(cam: CameraConfig) -> list[np.ndarray]:
    return [pixel_rays(cam.width, cam.height, cam.K, np.asarray(cam.D, np.float64), s, cam.model) for s in _SUB]


def _plane_albedo(rays: np.ndarray, r: np.ndarray, t: np.ndarray, paint, background: np.ndarray) -> np.ndarray:
    """Albedo (H, W, 3) where rays meet the plane z = 0 of a target posed X_cam = r X + t."""
    n = r[:, 2]
    denom = rays @ n
    s = (t @ n) / np.where(np.abs(denom) < 1e-9, 1e-9, denom)
    hit = rays * s[..., None]
    local = (hit - t) @ r
    colour = paint(local[..., 0], local[..., 1])
    front = (s > 0)[..., None] & ~np.isnan(colour)
    return np.where(front, np.nan_to_num(colour), background)


def _background(spec: CameraConfig, seed: int) -> np.ndarray:
    """A dim textured wall behind the target (so auto-exposure sees a room, not a void)."""
    noise = textures.NoiseTables(seed)
    v, u = np.mgrid[0:spec.height, 0:spec.width].astype(np.float32)
    g = 0.22 * (1 + 0.6 * noise.fbm(u * 0.004, v * 0.004, (0.9, 0.3, 0.1), 1))
    return np.repeat(g[..., None], 3, 2).astype(np.float32)


def _expose(cam: CameraSim, albedo: np.ndarray, lux: float, rng: np.random.Generator, index: int = 0,
            seed: int = 0) -> tuple[np.ndarray, float, float]:
    """The camera's image of a lit target (BGR uint8), with its exposure (s) and gain."""
    linear = cv2.GaussianBlur(albedo.astype(np.float32), (0, 0), cam.psf_sigma)
    if cam.truth.field is not None:
        from .uvc import UvcCamera

        webcam = UvcCamera(cam, index, seed, lux, 0)
        return webcam.still_frame(linear, None, 0.0, rng), *webcam.controls()
    exposure = cam.auto_exposure(linear, lux)
    return cam.expose(*cam.sensor_model(linear, exposure), rng), exposure.exposure_s, exposure.gain


def board_corners() -> np.ndarray:
    """(54, 3) inner corners in the board frame, row-major as cv2.findChessboardCorners orders a 9×6 grid."""
    nx, ny = BOARD_SQUARES[0] - 1, BOARD_SQUARES[1] - 1
    j, i = np.mgrid[0:ny, 0:nx]
    return np.stack([i.ravel() * BOARD_SQUARE_M, j.ravel() * BOARD_SQUARE_M, np.zeros(nx * ny)], 1)


def _checker(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    s = BOARD_SQUARE_M
    sx, sy = BOARD_SQUARES
    ix, iy = np.floor(x / s + 1), np.floor(y / s + 1)
    squares = (ix >= 0) & (ix < sx) & (iy >= 0) & (iy < sy)
    board = (x > -1.6 * s) & (x < (sx - 1 + 0.6) * s) & (y > -1.6 * s) & (y < (sy - 1 + 0.6) * s)
    black = squares & ((ix + iy) % 2 == 0)
    value = np.where(black, 0.035, 0.82)[..., None] * np.ones(3)
    return np.where(board[..., None], value, np.nan)


def _board_pose(spec: CameraConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random board pose whose corners all land inside the image with a margin."""
    corners = board_corners()
    centre = corners.mean(0)
    for _ in range(1000):
        r = rotation(rng.normal(0, 1, 3) * np.deg2rad([20, 20, 10]))
        px = rng.uniform([0.15 * spec.width, 0.15 * spec.height], [0.85 * spec.width, 0.85 * spec.height])
        ray = np.append(undistort(px[None], spec.K, spec.D, spec.model)[0], 1.0)
        t = ray / np.linalg.norm(ray) * rng.uniform(0.45, 0.95) - r @ centre
        cam_pts = corners @ r.T + t
        if np.any(cam_pts[:, 2] < 0.2) or abs(r[2, 2]) < 0.3:
            continue
        uv = project(cam_pts, spec.K, spec.D, spec.model)
        if np.all((uv > 25) & (uv < [spec.width - 25, spec.height - 25])):
            return r, t, uv
    raise RuntimeError(f"{spec.name}: no board pose fits the image")


def simulate_boards(truth: CameraTruth, out_dir: str | Path, count: int = 20, seed: int = 0, lux: float = 480.0,
                    index: int = 0) -> Path:
    """`count` checkerboard images (10×7 squares, 40 mm) at varied poses; returns the truth YAML path. `index`:
    the camera's place in its rig (a webcam's fixed-pattern noise is drawn by it)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xB0A2D]))
    spec = truth.camera
    cam = CameraSim(truth, build_scene(seed))
    subs = _sub_rays(spec)
    bg = _background(spec, seed)
    views = []
    for k in range(count):
        r, t, uv = _board_pose(spec, rng)
        albedo = sum(_plane_albedo(rays, r, t, _checker, bg) for rays in subs) / len(subs)
        noise = np.random.default_rng(np.random.SeedSequence([seed, 0xB0A2D, k]))
        img, exposure_s, gain = _expose(cam, albedo, lux, noise, index, seed)
        name = f"board_{k:03d}.png"
        cv2.imwrite(str(out / name), img)
        views.append({"image": name, "rvec": cv2.Rodrigues(r)[0].ravel().tolist(), "tvec": t.tolist(),
                      "exposure_s": exposure_s, "gain": gain,
                      "corners_px": np.round(uv, 4).tolist()})
    doc = {"camera": spec.name, "width": spec.width, "height": spec.height, "K": spec.K.tolist(),
           "D": np.asarray(spec.D).tolist(), "board": {"squares": list(BOARD_SQUARES),
                                                     "inner_corners": [BOARD_SQUARES[0] - 1, BOARD_SQUARES[1] - 1],
                                                     "square_m": BOARD_SQUARE_M},
           "pose": "X_cam = R(rvec) X_board + tvec; board corner (i, j) at (i, j, 0) * square_m",
           "views": views}
    path = out / "boards.yaml"
    path.write_text(dump_yaml(doc))
    return path


def simulate_chart(truth: CameraTruth, out_dir: str | Path, count: int = 3, seed: int = 0, lux: float = 480.0,
                   reference: str = "xrite2014", index: int = 0) -> Path:
    """`count` frames of a 24-patch chart filling the centre of the view, under one light (`index`: as for
    `simulate_boards`)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    patches = chart_patches(reference)
    albedos = srgb_decode(reference_srgb(reference)).reshape(CHART_ROWS, CHART_COLS, 3)
    size, gap = 0.05, 0.012
    pitch = size + gap

    def paint(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        col, row = np.floor(x / pitch), np.floor(y / pitch)
        inside = (col >= 0) & (col < 6) & (row >= 0) & (row < 4)
        in_patch = inside & (x - col * pitch < size) & (y - row * pitch < size)
        frame = (x > -gap) & (x < 6 * pitch) & (y > -gap) & (y < 4 * pitch)
        ci, ri = np.clip(col, 0, 5).astype(int), np.clip(row, 0, 3).astype(int)
        colour = np.where(in_patch[..., None], albedos[ri, ci], 0.03)
        return np.where(frame[..., None], colour, np.nan)

    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xC4A27]))
    spec = truth.camera
    cam = CameraSim(truth, build_scene(seed))
    subs = _sub_rays(spec)
    bg = _background(spec, seed)
    views = []
    width_m, height_m = 6 * pitch - gap, 4 * pitch - gap
    for k in range(count):
        r = rotation(rng.normal(0, np.deg2rad(5), 3))
        dist = 0.42 + 0.04 * k
        t = np.array([0.0, 0.0, dist]) - r @ np.array([width_m / 2, height_m / 2, 0])
        albedo = sum(_plane_albedo(rays, r, t, paint, bg) for rays in subs) / len(subs)
        noise = np.random.default_rng(np.random.SeedSequence([seed, 0xC4A27, k]))
        img, exposure_s, gain = _expose(cam, albedo, lux, noise, index, seed)
        name = f"chart_{k:03d}.png"
        cv2.imwrite(str(out / name), img)
        corners = []
        for p in patches:
            x0, y0 = (p.col - 1) * pitch, (p.row - 1) * pitch
            quad = np.array([[x0, y0, 0], [x0 + size, y0, 0], [x0 + size, y0 + size, 0], [x0, y0 + size, 0]])
            corners.append(np.round(project(quad @ r.T + t, spec.K, spec.D, spec.model), 3).tolist())
        views.append({"image": name, "exposure_s": exposure_s, "gain": gain, "patch_corners_px": corners})
    gains, offsets = truth.response.correction()
    doc = {"camera": spec.name, "lux": lux,
           "reference": f"{reference}: X-Rite xyY (D50) as sRGB (D65, Bradford), via colour-science",
           "patches": [{"index": p.index, "row": p.row, "col": p.col, "name": p.name, "srgb": list(p.srgb)}
                       for p in patches], "views": views,
           "true_response": {"gain": list(truth.response.gain), "offset": list(truth.response.offset),
                             "gamma": list(truth.response.gamma)},
           "true_correction": {"gains": gains, "offsets": offsets}}
    path = out / "chart.yaml"
    path.write_text(dump_yaml(doc))
    return path
