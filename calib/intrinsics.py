"""Intrinsic calibration of one camera from checkerboard views (DESIGN.md §1).

OpenCV's calibration (pinhole: k1, k2, p1, p2, k3; fisheye: equidistant k1..k4), with what a user needs to
trust the result: the RMS and every view's own error, views left out with the reason (no board found, or
an error far above the others: a mis-detected corner or a blurred frame), the uncertainty of the principal
point (extrinsics inherit it: on a 1280-px, 96° camera one pixel of principal point is ~0.1° of camera
angle), and how much of the image the corners covered (distortion is only known where corners were).

From a recording the frames are chosen automatically: every candidate is checked for a board on a
half-resolution copy, blurred ones are dropped (board sharpness well below the camera's best), and the
rest are picked greedily for diversity (board position, size and tilt), so a minute of waving a board gives
a few dozen distinct views instead of 1800 near-duplicates.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from .board import Board, BoardView, board_sharpness, find_board
from .rig import CameraConfig

MIN_VIEWS = 5  # fewer views than this cannot separate focal length, principal point and distortion
OUTLIER_MIN_PX = 1.5  # a view is an outlier when its error is above this …
OUTLIER_RATIO = 4.0  # … and above this many times the median view error
MAX_REJECT_ROUNDS = 3
COVERAGE_GRID = (8, 6)  # image cells counted for the coverage share
DEFAULT_MAX_VIEWS = 30
BLURRED_SHARE = 0.5  # a frame whose board scores below this share of the sharp boards' level is blurred
DUPLICATE_DISTANCE = 0.04  # footprint distance under which a view adds nothing to those already chosen


class IntrinsicsError(ValueError):
    """Calibration cannot be done with these images; the message says why and what to capture."""


@dataclass
class ViewResult:
    """One image: its error when used, or why it was left out."""

    name: str
    rms_px: float | None = None
    used: bool = False
    reason: str = ""
    corners: np.ndarray | None = None  # (N, 2) detected
    residuals: np.ndarray | None = None  # (N, 2) reprojected − detected


@dataclass
class IntrinsicsResult:
    camera: str
    model: str
    width: int
    height: int
    K: np.ndarray
    D: np.ndarray
    rms_px: float
    std: dict[str, float]  # one-sigma uncertainty of fx, fy, cx, cy (px)
    views: list[ViewResult]
    coverage: float  # share of image cells (8×6) holding a corner of a used view
    fix_aspect: bool = False
    skipped: dict[str, int] = field(default_factory=dict)  # frames not considered, by reason (recordings)

    @property
    def used(self) -> list[ViewResult]:
        return [v for v in self.views if v.used]

    @property
    def principal_point_deg(self) -> tuple[float, float]:
        """The principal point's one-sigma uncertainty as a camera angle (degrees), horizontal and vertical."""
        return (float(np.degrees(np.arctan(self.std["cx"] / self.K[0, 0]))),
                float(np.degrees(np.arctan(self.std["cy"] / self.K[1, 1]))))

    def apply(self, camera: CameraConfig) -> CameraConfig:
        """The rig camera with these intrinsics (its mounting and colour kept)."""
        if (camera.width, camera.height) != (self.width, self.height):
            raise IntrinsicsError(f"images are {self.width}×{self.height}, the rig's {camera.name} is "
                                  f"{camera.width}×{camera.height}")
        return replace(camera, model=self.model, K=self.K.copy(), D=self.D.copy())

    def summary(self) -> dict:
        """Plain figures for `--json` and the report."""
        return {
            "camera": self.camera, "model": self.model, "image_size": [self.width, self.height],
            "rms_px": round(self.rms_px, 4), "fx": float(self.K[0, 0]), "fy": float(self.K[1, 1]),
            "cx": float(self.K[0, 2]), "cy": float(self.K[1, 2]), "D": [float(v) for v in self.D],
            "std_px": {k: round(v, 4) for k, v in self.std.items()},
            "principal_point_std_deg": [round(v, 4) for v in self.principal_point_deg],
            "coverage": round(self.coverage, 3), "fix_aspect": self.fix_aspect,
            "views_used": len(self.used), "views_left_out": len(self.views) - len(self.used),
            "views": [{"name": v.name, "used": v.used, "rms_px": None if v.rms_px is None else round(v.rms_px, 4),
                       **({"reason": v.reason} if v.reason else {})} for v in self.views],
            **({"frames_skipped": self.skipped} if self.skipped else {}),
        }


# ------------------------------------------------------------------------------------------ finding views


def find_views(images: Iterable[tuple[str, np.ndarray]], board: Board) -> tuple[list[BoardView], list[ViewResult]]:
    """Boards found in named images, and the images without one (with the reason)."""
    found, missing = [], []
    for name, image in images:
        view = find_board(image, board, name)
        if view is None:
            missing.append(ViewResult(name, reason=f"no {board.cols}×{board.rows}-square board found (the whole "
                                                   f"board must be in view)"))
        else:
            found.append(view)
    return found, missing


@dataclass
class Candidate:
    """A recording frame with a board: where the board is, how sharp, and how to get the full image."""

    name: str
    footprint: np.ndarray
    sharpness: float
    load: object  # () -> full-resolution image


def choose_diverse(candidates: list[Candidate], max_views: int = DEFAULT_MAX_VIEWS) -> tuple[list[Candidate], dict]:
    """Sharp candidates picked greedily for diversity: the sharpest first, then always the one farthest (in
    board position, size and tilt) from those chosen, until `max_views` or nothing new is left."""
    skipped = {"blurred": 0, "near-duplicate": 0}
    if not candidates:
        return [], skipped
    level = float(np.percentile([c.sharpness for c in candidates], 90))
    sharp = [c for c in candidates if c.sharpness >= BLURRED_SHARE * level]
    skipped["blurred"] = len(candidates) - len(sharp)
    feats = np.array([c.footprint for c in sharp]) * [1.0, 1.0, 1.5, 1.0]  # size matters a little more
    chosen = [int(np.argmax([c.sharpness for c in sharp]))]
    dist = np.linalg.norm(feats - feats[chosen[0]], axis=1)
    while len(chosen) < max_views:
        k = int(np.argmax(dist))
        if dist[k] < DUPLICATE_DISTANCE:
            break
        chosen.append(k)
        dist = np.minimum(dist, np.linalg.norm(feats - feats[k], axis=1))
    skipped["near-duplicate"] = len(sharp) - len(chosen)
    return [sharp[k] for k in chosen], skipped


def scan_frames(frames: Iterable[tuple[str, object]], board: Board, decode_half, decode_full
                ) -> tuple[list[Candidate], int]:
    """Candidates among recording frames: (name, payload) pairs, decoded at half resolution to look for the
    board (fast check), at full resolution only when chosen. Returns the candidates and how many frames
    were looked at."""
    candidates, seen = [], 0
    for name, payload in frames:
        seen += 1
        half = decode_half(payload)
        if half is None:  # a damaged frame: not a board
            continue
        view = find_board(half, board, name, fast=True)
        if view is None:
            continue
        h, w = half.shape[:2]
        candidates.append(Candidate(name, view.footprint(w, h), board_sharpness(half, view),
                                    lambda p=payload: decode_full(p)))
    return candidates, seen


# --------------------------------------------------------------------------------------------- calibrating


def _coverage(views: list[ViewResult], width: int, height: int) -> float:
    gx, gy = COVERAGE_GRID
    cells = np.zeros((gy, gx), bool)
    for v in views:
        if v.used and v.corners is not None:
            ix = np.clip((v.corners[:, 0] / width * gx).astype(int), 0, gx - 1)
            iy = np.clip((v.corners[:, 1] / height * gy).astype(int), 0, gy - 1)
            cells[iy, ix] = True
    return float(cells.mean())


def _calibrate_pinhole(obj: list[np.ndarray], img: list[np.ndarray], size: tuple[int, int], fix_aspect: bool):
    flags = cv2.CALIB_FIX_ASPECT_RATIO if fix_aspect else 0
    k0 = np.eye(3) if fix_aspect else None  # fx/fy is kept at the initial matrix's ratio: 1
    rms, k, d, rvecs, tvecs, std_i, _std_e, _per_view = cv2.calibrateCameraExtended(obj, img, size, k0, None,
                                                                                     flags=flags)
    std = std_i.ravel()
    sigma = {"fx": float(std[0]), "fy": float(std[1]), "cx": float(std[2]), "cy": float(std[3])}
    if fix_aspect:  # OpenCV reports the shared focal length's sigma under fy
        sigma["fx"] = sigma["fy"] = max(sigma["fx"], sigma["fy"])
    residuals = [cv2.projectPoints(o, r, t, k, d)[0].reshape(-1, 2) - i.reshape(-1, 2)
                 for o, i, r, t in zip(obj, img, rvecs, tvecs)]
    return k, d.ravel()[:5], residuals, sigma


def _fisheye_project(obj: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, k: np.ndarray, d: np.ndarray) -> np.ndarray:
    return cv2.fisheye.projectPoints(obj.reshape(-1, 1, 3).astype(np.float64), rvec, tvec, k, d)[0].reshape(-1, 2)


def _calibrate_fisheye(obj: list[np.ndarray], img: list[np.ndarray], size: tuple[int, int]):
    flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-10)
    o64 = [o.reshape(-1, 1, 3).astype(np.float64) for o in obj]
    i64 = [i.reshape(-1, 1, 2).astype(np.float64) for i in img]
    try:
        _rms, k, d, rvecs, tvecs = cv2.fisheye.calibrate(o64, i64, size, None, None, flags=flags, criteria=crit)
    except cv2.error as err:
        raise IntrinsicsError(f"fisheye calibration did not converge ({' '.join(str(err).split())[-80:]}); "
                              f"add views with the board near the image corners") from None
    d = d.ravel()
    residuals = [_fisheye_project(o, r, t, k, d) - i.reshape(-1, 2) for o, i, r, t in zip(obj, img, rvecs, tvecs)]
    sigma = _fisheye_sigma(obj, img, k, d, rvecs, tvecs, residuals)
    return k, d, residuals, sigma


def _fisheye_sigma(obj, img, k, d, rvecs, tvecs, residuals) -> dict[str, float]:
    """One-sigma uncertainty of fx, fy, cx, cy from the Jacobian at the solution (OpenCV's fisheye module
    reports none): σ² (JᵀJ)⁻¹ over intrinsics and every view's pose, σ² from the residuals."""
    n_views = len(obj)
    base = np.concatenate([[k[0, 0], k[1, 1], k[0, 2], k[1, 2]], d])
    poses = np.concatenate([np.concatenate([np.ravel(r), np.ravel(t)]) for r, t in zip(rvecs, tvecs)])
    x0 = np.concatenate([base, poses])

    def resid(x: np.ndarray) -> np.ndarray:
        kk = np.array([[x[0], 0, x[2]], [0, x[1], x[3]], [0, 0, 1]])
        out = []
        for v in range(n_views):
            p = x[8 + 6 * v: 14 + 6 * v]
            out.append((_fisheye_project(obj[v], p[:3].reshape(3, 1), p[3:].reshape(3, 1), kk, x[4:8])
                        - img[v].reshape(-1, 2)).ravel())
        return np.concatenate(out)

    r0 = resid(x0)
    jac = np.empty((len(r0), len(x0)))
    for j in range(len(x0)):
        h = 1e-6 * max(1.0, abs(x0[j]))
        xp = x0.copy()
        xp[j] += h
        jac[:, j] = (resid(xp) - r0) / h
    dof = max(len(r0) - len(x0), 1)
    cov = np.linalg.pinv(jac.T @ jac) * float(r0 @ r0) / dof
    s = np.sqrt(np.maximum(np.diag(cov)[:4], 0))
    return {"fx": float(s[0]), "fy": float(s[1]), "cx": float(s[2]), "cy": float(s[3])}


def calibrate(views: list[BoardView], board: Board, size: tuple[int, int], camera: str = "", model: str = "pinhole",
              fix_aspect: bool = False, left_out: list[ViewResult] | None = None) -> IntrinsicsResult:
    """K and D from the views, rejecting outlier views (error above both OUTLIER_MIN_PX and OUTLIER_RATIO ×
    the median) and calibrating again, up to MAX_REJECT_ROUNDS times."""
    if model == "fisheye" and fix_aspect:
        raise IntrinsicsError("--fix-aspect is a pinhole option; OpenCV's fisheye model has none")
    results = {v.name: ViewResult(v.name, corners=v.corners) for v in views}
    active = list(views)
    obj_pts = board.object_points()
    for _round in range(MAX_REJECT_ROUNDS + 1):
        if len(active) < MIN_VIEWS:
            raise IntrinsicsError(_too_few(len(active), len(views), left_out, board))
        obj = [obj_pts] * len(active)
        img = [v.corners.reshape(-1, 1, 2) for v in active]
        if model == "fisheye":
            k, d, residuals, sigma = _calibrate_fisheye(obj, img, size)
        else:
            k, d, residuals, sigma = _calibrate_pinhole(obj, img, size, fix_aspect)
        errors = np.array([float(np.sqrt((r ** 2).sum(1).mean())) for r in residuals])
        limit = max(OUTLIER_MIN_PX, OUTLIER_RATIO * float(np.median(errors)))
        bad = errors > limit
        if not bad.any() or _round == MAX_REJECT_ROUNDS:
            break
        for v, e in zip(active, errors):
            if e > limit:
                r = results[v.name]
                r.rms_px, r.used = float(e), False
                r.reason = (f"error {e:.2f} px is {e / np.median(errors):.0f}× the median view's "
                            f"{np.median(errors):.2f} px: blurred, moving or mis-detected corners")
        active = [v for v, b in zip(active, bad) if not b]
    for v, e, r in zip(active, errors, residuals):
        res = results[v.name]
        res.rms_px, res.used, res.residuals, res.reason = float(e), True, r, ""
    all_res = np.concatenate(residuals)
    rms = float(np.sqrt((all_res ** 2).sum(1).mean()))
    ordered = [results[v.name] for v in views] + list(left_out or [])
    width, height = size
    return IntrinsicsResult(camera, model, width, height, k, np.asarray(d, np.float64), rms, sigma, ordered,
                            _coverage(ordered, width, height), fix_aspect)


def _too_few(active: int, found: int, left_out: list[ViewResult] | None, board: Board) -> str:
    missing = len(left_out or [])
    what = f"{board.cols}×{board.rows}-square board"
    if found == 0:
        images = "the image" if missing == 1 else f"any of the {missing} images"
        return (f"no {what} found in {images}: check --board (squares, not inner corners: "
                f"a 9×6-corner board is 10x7) and that the whole board is in view")
    return (f"only {active} usable views of the {what} ({found} found, {missing} without a board, "
            f"{found - active} rejected as outliers); need at least {MIN_VIEWS}: capture the board at more "
            f"positions and tilts, filling the image")
