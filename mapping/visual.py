"""The rig's motion from its cameras: corners tracked between consecutive frames of each camera, lifted to
metric 3-D with the LiDAR's depth where they were seen, and one velocity solved for the whole rig.

Per camera and frame, corners are found where the LiDAR's band crosses the image (a 16-beam sensor sees
±10°, a small part of a 96° camera); each corner takes its depth from the plane through the nearest
projected LiDAR points (a wall between two rings is still a wall), and corners whose neighbourhood is not
one surface (an edge, a thin object before a wall) get none. The next frame of the same camera finds them
again by pyramidal Lucas–Kanade, checked forwards and backwards. The rig moves at one velocity over a
rotation, so all four cameras' tracks, each over its own frame interval, constrain one twist (v, ω) of the
LiDAR frame; it is solved by Gauss–Newton from the LiDAR's own estimate with a Huber loss and a cut of the
worst residuals (moving people, reflections). Metric from the start, no scale to recover. (Solving for the
rotation's end pose instead, each frame at its place between the last pose and this one, extrapolates by
up to 5× from frames in the middle of the rotation and oscillates: a velocity does not feed errors back.)
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from functools import cached_property

import cv2
import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from calib.camera import project, rescaled_pixels, undistort
from calib.rig import CameraConfig
from calib.types import CameraFrame

from .degeneracy import neighbourhood_plane
from .lie import se3_exp_into, se3_exp_many

MASK_POINTS = 3000
CROP_MARGIN_PX = 8  # round the corner mask: beyond what the corner measure (Sobel 3, block 5) and its 3×3 maximum see
REPEAT_GREY_LEVELS = 0.2  # mean absolute difference at tracking resolution
REST_PX = 0.1  # median corner motion (tracking resolution) below which a camera saw nothing move
REST_M_S = 0.005  # and the rig's speed from all cameras below which it stands still
# ... or, in noisy (dark) frames, where corners jitter by 0.1–0.4 px between two frames of a still scene, a
# twist (speed and turn rate) within this many standard deviations of none, and slower than REST_NOISY_M_S
# (so that taking a slow start for rest costs at most a few millimetres, once)
REST_NOISE = 2.5
REST_NOISY_M_S = 0.02
# ... or a twist slower than REST_M_S, turning slower than REST_TURN_RAD_S (what REST_PX allows of a turn: 0.1 px
# at half resolution of a 96° webcam over a field webcam's 0.1 s frame interval at 0.5 lx), and sure to within
# REST_M_S in every direction (so that a direction the tracks barely see does not pass for rest): a still
# 0.5 lx scene's twist scatters by 0.3–1.8 mm/s and 0.006–0.06°/s, more than its own standard deviations say
# (they count every track as independent), and by `indistinct` alone every fourth rotation fell out of rest
REST_TURN_RAD_S = 0.0035


@dataclass(frozen=True)
class VisualConfig:
    scale: float = 0.5  # tracking resolution (of the camera's)
    max_corners: int = 160  # per camera and frame
    corner_quality: float = 0.005
    corner_spacing_px: int = 9  # at tracking resolution
    lk_window_px: int = 15
    lk_levels: int = 3
    # while the scene stood still at the last frame its corners are where they were: no pyramid at all finds
    # them as far as a trolley starting from rest moves them in a rotation (under a pixel; the window reaches
    # ~7 px), at a quarter of the cost; corners it loses (a jolt) end the rest, and the next frame gets
    # `lk_levels`
    lk_levels_at_rest: int = 0
    max_round_trip_px: float = 0.4  # forwards then backwards must come back this close
    depth_neighbours: int = 32
    min_neighbours: int = 12
    depth_radius_px: float = 40.0  # at full resolution: reaches the rings above and below
    max_plane_rms_m: float = 0.03  # the LiDAR's range noise, not an edge
    min_spread_m: float = 0.008
    max_gap_s: float = 0.25  # frames further apart than this are not tracked between
    huber_px: float = 1.0
    reject_px: float = 3.0
    min_tracks: int = 40  # over all cameras; fewer and the motion is the LiDAR's alone
    # and at least this share of them must agree with the solved motion (within reject_px): lit frames keep
    # 0.93–1.0 of their tracks (0.8 with a fifth on moving people), noisy dark webcam frames whose motion
    # misled the odometry 0.6
    min_inlier_share: float = 0.7
    # while the rig travels faster than this, cameras looking within acos(max_axis_cos) of the direction of
    # travel sit out: their corners barely move with it (a camera facing down a corridor sees its axis as a
    # slow expansion about the vanishing point), so they add cost and noise, not constraint
    min_travel_m_s: float = 0.1
    max_axis_cos: float = 0.7


@dataclass
class Landmarks:
    """One camera's last frame: its grey image at tracking resolution, the corners found in it and their
    3-D points in that camera's frame at the frame's time."""

    stamp: float
    grey: np.ndarray
    pixels: np.ndarray  # (N, 2) float32, tracking resolution
    points: np.ndarray  # (N, 3) camera frame


@dataclass
class Tracks:
    """One camera's corners found again in its next frame."""

    camera: CameraConfig
    start: float  # the first frame's time
    dt: float  # seconds from the first frame to the second
    points: np.ndarray  # (N, 3) in the camera's frame at the first
    seen: np.ndarray  # (N, 2) normalised undistorted coordinates in the second
    moved_px: float = 0.0  # median distance the corners moved (tracking resolution)


@dataclass(frozen=True)
class VisualMotion:
    """The rig's twist (v m/s, ω rad/s, LiDAR frame) and its information (6×6, per (m/s)² and (rad/s)²,
    from the reprojection residuals in pixels), with the tracks it stands on and the time it holds at (the
    middle of the frame intervals, which lies before the middle of the rotation)."""

    twist: np.ndarray
    information: np.ndarray
    time: float
    tracks: int
    cameras: int
    rms_px: float

    def given_rotation(self, omega: np.ndarray) -> np.ndarray:
        """The twist with its angular rate set to `omega` and the velocity moved as the residuals want it then
        (a camera cannot tell a small pitch from a small rise at a distance: the two are correlated)."""
        h = self.information
        v = self.twist[:3] - np.linalg.solve(h[:3, :3], h[:3, 3:] @ (np.asarray(omega) - self.twist[3:]))
        return np.concatenate([v, omega])

    @cached_property
    def covariance(self) -> np.ndarray | None:
        """The twist's covariance (6×6), None where the tracks leave it undetermined; found once (the rest
        tests, the fusion's sureness along the open directions ask for it)."""
        try:
            return np.linalg.inv(self.information)
        except np.linalg.LinAlgError:
            return None

    @property
    def speed_m_s(self) -> float:
        return float(np.linalg.norm(self.twist[:3]))

    @property
    def indistinct(self) -> bool:
        """Whether the tracks cannot tell this twist from none: speed and turn rate both within `REST_NOISE`
        standard deviations of zero, each along its own direction, and the speed below `REST_NOISY_M_S`."""
        cov = self.covariance
        if self.speed_m_s >= REST_NOISY_M_S or cov is None:
            return False
        for part in (slice(0, 3), slice(3, 6)):
            x = self.twist[part]
            size = float(np.linalg.norm(x))
            if size > 0 and size ** 2 >= REST_NOISE ** 2 * float(x @ cov[part, part] @ x) / size ** 2:
                return False
        return True

    @cached_property
    def sure(self) -> bool:
        """Whether the tracks pin the twist down in every direction: its speed to within REST_M_S and its turn
        rate to within REST_TURN_RAD_S (one standard deviation), so that no move of the rig goes unseen (one
        camera alone, or far corners only, leave a direction open)."""
        cov = self.covariance
        return cov is not None and (float(np.linalg.eigvalsh(cov[:3, :3]).max()) < REST_M_S ** 2
                and float(np.linalg.eigvalsh(cov[3:, 3:]).max()) < REST_TURN_RAD_S ** 2)

    @property
    def slow(self) -> bool:
        """Whether the twist is slower than REST_M_S and REST_TURN_RAD_S, and sure."""
        return self.speed_m_s < REST_M_S and float(np.linalg.norm(self.twist[3:])) < REST_TURN_RAD_S and self.sure

    def translation_sigma(self, direction: np.ndarray, dt: float) -> float:
        """Standard deviation (m) of the motion over `dt` along a unit direction."""
        cov = self.covariance
        if cov is None:
            return float("inf")
        d = np.asarray(direction, np.float64)
        return float(np.sqrt(max(d @ cov[:3, :3] @ d, 0.0))) * dt


def _to_full(pixels: np.ndarray, scale: float) -> np.ndarray:
    """Tracking-resolution pixel centres → full-resolution pixel coordinates."""
    return (pixels.astype(np.float64) + 0.5) / scale - 0.5


def lidar_mask(uv: np.ndarray, shape: tuple[int, int], cell: int = 16) -> np.ndarray:
    """Where the projected LiDAR points (pixels at the mask's resolution) cover the image, as an 8-bit
    mask for corner detection: cells holding a point, grown by one cell."""
    h, w = shape
    gh, gw = -(-h // cell), -(-w // cell)
    grid = np.zeros((gh, gw), np.uint8)
    ij = (uv // cell).astype(np.int64)
    ok = (ij[:, 0] >= 0) & (ij[:, 0] < gw) & (ij[:, 1] >= 0) & (ij[:, 1] < gh)
    grid[ij[ok, 1], ij[ok, 0]] = 255
    grid = cv2.dilate(grid, np.ones((3, 3), np.uint8))
    return cv2.resize(grid, (gw * cell, gh * cell), interpolation=cv2.INTER_NEAREST)[:h, :w]


def plane_depths(rays: np.ndarray, points: np.ndarray, cfg: VisualConfig, focal: float) -> np.ndarray:
    """Depth (z, m) of each ray (N, 2 normalised coordinates) on the plane through its nearest camera-frame
    points (M, 3); NaN where the neighbourhood is no single surface, is one ring's line, or is seen edge-on.
    The plane averages the LiDAR's range noise (1–2 cm a point) over its neighbours. The fit is one numba
    pass over cKDTree's neighbours (`_plane_fit`; `plane_depths_reference` is its numpy form)."""
    out = np.full(len(rays), np.nan)
    pts = np.ascontiguousarray(points[points[:, 2] > 0.1], np.float64)
    if len(pts) < cfg.min_neighbours or len(rays) == 0:
        return out
    norm = pts[:, :2] / pts[:, 2:3]
    # queried once: a tree built without balancing builds in half the time and answers the same
    tree = cKDTree(norm, balanced_tree=False, compact_nodes=False)
    _, idx = tree.query(rays, k=cfg.depth_neighbours, distance_upper_bound=cfg.depth_radius_px / focal)
    _plane_fit(np.ascontiguousarray(rays, np.float64), pts, np.ascontiguousarray(idx, np.int64), cfg.min_neighbours,
               cfg.max_plane_rms_m, cfg.min_spread_m, out)
    return out


@njit(cache=True, nogil=True)
def _plane_fit(rays, pts, idx, min_neighbours, max_rms, min_spread, out):
    """Per ray: the plane through its neighbours (`neighbourhood_plane`; cKDTree marks a missing one with
    index len(pts)), the ray's depth on it, kept as `plane_depths` says."""
    n_pts = pts.shape[0]
    a = np.empty((3, 3))
    v = np.empty((3, 3))
    for f in range(rays.shape[0]):
        count, cx, cy, cz, lo, mid, _hi = neighbourhood_plane(pts, idx[f], a, v)
        if count < min_neighbours:
            continue
        z_lo, z_hi = np.inf, -np.inf
        for j in range(idx.shape[1]):
            q = idx[f, j]
            if q < n_pts:
                z_lo = min(z_lo, pts[q, 2])
                z_hi = max(z_hi, pts[q, 2])
        nx, ny, nz = v[0, lo], v[1, lo], v[2, lo]
        rx, ry = rays[f, 0], rays[f, 1]
        along = nx * rx + ny * ry + nz
        if abs(along) <= 1e-6:
            continue
        z = (nx * cx + ny * cy + nz * cz) / along
        if (math.sqrt(max(a[lo, lo], 0.0)) < max_rms and math.sqrt(max(a[mid, mid], 0.0)) > min_spread
                and abs(along) / math.sqrt(rx * rx + ry * ry + 1.0) > 0.15 and 0.9 * z_lo < z < 1.1 * z_hi):
            out[f] = z


def plane_depths_reference(rays: np.ndarray, points: np.ndarray, cfg: VisualConfig, focal: float) -> np.ndarray:
    """numpy reference of `plane_depths`."""
    out = np.full(len(rays), np.nan)
    pts = points[points[:, 2] > 0.1]
    if len(pts) < cfg.min_neighbours or len(rays) == 0:
        return out
    norm = pts[:, :2] / pts[:, 2:3]
    dist, idx = cKDTree(norm).query(rays, k=cfg.depth_neighbours, distance_upper_bound=cfg.depth_radius_px / focal)
    near = np.isfinite(dist)  # (F, k)
    count = near.sum(1)
    enough = count >= cfg.min_neighbours
    if not enough.any():
        return out
    m = near[enough].astype(np.float64)[:, :, None]
    nb = pts[np.where(near[enough], idx[enough], 0)]  # (F, k, 3), unused slots weighted 0
    n = count[enough][:, None].astype(np.float64)
    centre = (nb * m).sum(1) / n
    c = (nb - centre[:, None]) * m
    w, v = np.linalg.eigh(np.einsum("fki,fkj->fij", c, c) / n[:, :, None])
    normal = v[:, :, 0]
    ray = np.column_stack([rays[enough], np.ones(int(enough.sum()))])
    along = np.einsum("fi,fi->f", normal, ray)
    z = np.einsum("fi,fi->f", normal, centre) / np.where(np.abs(along) > 1e-6, along, np.nan)
    near_z = np.where(near[enough], nb[:, :, 2], np.nan)
    ok = ((np.sqrt(np.maximum(w[:, 0], 0.0)) < cfg.max_plane_rms_m)
          & (np.sqrt(np.maximum(w[:, 1], 0.0)) > cfg.min_spread_m)  # two rings or more, not one ring's line
          & (np.abs(along) / np.linalg.norm(ray, axis=1) > 0.15)  # not a surface seen edge-on
          & (z > 0.9 * np.nanmin(near_z, 1)) & (z < 1.1 * np.nanmax(near_z, 1)))
    out[np.flatnonzero(enough)[ok]] = z[ok]
    return out


def view_bounds(camera: CameraConfig) -> tuple[float, float]:
    """The largest |x/z| and |y/z| a camera sees (from its image border, a tenth more): the LiDAR points
    worth projecting."""
    key = (camera.K.tobytes(), np.asarray(camera.D).tobytes(), camera.model, camera.width, camera.height)
    hit = _BOUNDS.get(key)
    if hit is None:
        w, h = camera.width, camera.height
        u = np.linspace(0, w - 1, 33)
        v = np.linspace(0, h - 1, 19)
        border = np.vstack([np.column_stack([u, np.zeros_like(u)]), np.column_stack([u, np.full_like(u, h - 1)]),
                            np.column_stack([np.zeros_like(v), v]), np.column_stack([np.full_like(v, w - 1), v])])
        xy = np.abs(undistort(border, camera.K, camera.D, camera.model))
        hit = _BOUNDS[key] = (1.1 * float(xy[:, 0].max()), 1.1 * float(xy[:, 1].max()))
    return hit


_BOUNDS: dict[tuple, tuple[float, float]] = {}


def detect(frame: CameraFrame, camera: CameraConfig, points_cam: np.ndarray, cfg: VisualConfig,
           grey: np.ndarray | None = None) -> Landmarks:
    """Corners of a frame where the LiDAR sees (its points in the camera's frame at the frame's time), with
    their 3-D points in that frame."""
    grey = frame.grey(cfg.scale) if grey is None else grey
    empty = Landmarks(frame.stamp, grey, np.zeros((0, 2), np.float32), np.zeros((0, 3)))
    z = points_cam[:, 2]
    bx, by = view_bounds(camera)
    front = points_cam[(z > 0.1) & (np.abs(points_cam[:, 0]) < bx * z) & (np.abs(points_cam[:, 1]) < by * z)]
    if len(front) < cfg.min_neighbours:
        return empty
    k, d = camera.K, camera.D
    uv_full = project(front[:: max(1, len(front) // MASK_POINTS)], k, d, camera.model)  # the mask is coarse
    mask = lidar_mask(rescaled_pixels(uv_full, cfg.scale), grey.shape)
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    if not len(rows):
        return empty
    # only the part of the image the mask covers (the LiDAR's band is a strip of it): every masked pixel's corner
    # measure and its 3×3 maximum reach 4 px, so the corners are the same, at about half the cost
    r0, c0 = max(int(rows[0]) - CROP_MARGIN_PX, 0), max(int(cols[0]) - CROP_MARGIN_PX, 0)
    r1, c1 = int(rows[-1]) + 1 + CROP_MARGIN_PX, int(cols[-1]) + 1 + CROP_MARGIN_PX
    corners = cv2.goodFeaturesToTrack(np.ascontiguousarray(grey[r0:r1, c0:c1]), cfg.max_corners, cfg.corner_quality,
                                      cfg.corner_spacing_px, mask=np.ascontiguousarray(mask[r0:r1, c0:c1]),
                                      blockSize=5)
    if corners is None:
        return empty
    pixels = corners.reshape(-1, 2).astype(np.float32) + np.array([c0, r0], np.float32)
    rays = undistort(_to_full(pixels, cfg.scale), k, d, camera.model, backend="numba")
    z = plane_depths(rays, front, cfg, float(k[0, 0]))
    ok = np.isfinite(z)
    return Landmarks(frame.stamp, grey, pixels[ok], np.column_stack([rays[ok] * z[ok, None], z[ok]]))


def track(previous: Landmarks, frame: CameraFrame, camera: CameraConfig, cfg: VisualConfig,
          grey: np.ndarray, at_rest: bool = False) -> Tracks | None:
    """The previous frame's corners found in this one (LK forwards and back), or None when too far apart;
    `at_rest`: the scene stood still at the previous frame (`VisualConfig.lk_levels_at_rest`)."""
    if len(previous.pixels) == 0 or not 0 < frame.stamp - previous.stamp <= cfg.max_gap_s:
        return None
    levels = cfg.lk_levels_at_rest if at_rest else cfg.lk_levels
    lk = dict(winSize=(cfg.lk_window_px, cfg.lk_window_px), maxLevel=levels,
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    p0 = previous.pixels.reshape(-1, 1, 2)
    p1, ok1, _ = cv2.calcOpticalFlowPyrLK(previous.grey, grey, p0, None, **lk)
    back, ok2, _ = cv2.calcOpticalFlowPyrLK(grey, previous.grey, p1, None, **lk)
    h, w = grey.shape
    p1 = p1.reshape(-1, 2)
    good = ((ok1.ravel() == 1) & (ok2.ravel() == 1)
            & (np.linalg.norm(back.reshape(-1, 2) - previous.pixels, axis=1) < cfg.max_round_trip_px)
            & (p1[:, 0] >= 0) & (p1[:, 0] <= w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= h - 1))
    if not good.any():
        return None
    seen = undistort(_to_full(p1[good], cfg.scale), camera.K, camera.D, camera.model, backend="numba")
    moved = float(np.median(np.linalg.norm(p1[good] - previous.pixels[good], axis=1)))
    return Tracks(camera, previous.stamp, frame.stamp - previous.stamp, previous.points[good], seen, moved)


def _still(motion: VisualMotion, tracks: Sequence[Tracks]) -> bool:
    """Whether the tracks saw the scene stand still: every camera's corners moved less than REST_PX and the
    rig slower than REST_M_S, or (noisy frames) a twist the tracks cannot tell from none, or one slow and
    sure enough (`VisualMotion.slow`)."""
    lit = all(t.moved_px < REST_PX for t in tracks) and motion.speed_m_s < REST_M_S
    return lit or motion.indistinct or motion.slow


def repeated(previous: np.ndarray, grey: np.ndarray) -> bool:
    """Whether a frame is its camera's previous picture again (UVC cameras resend one when a frame is late):
    sensor noise alone keeps two real frames further apart than `REPEAT_GREY_LEVELS`, even of a still scene."""
    if previous.shape != grey.shape:
        return False
    # (the L1 norm's sum of absolute differences is the mean's, exactly, in one pass: 0.01 against 0.12 ms)
    return cv2.norm(previous, grey, cv2.NORM_L1) / grey.size < REPEAT_GREY_LEVELS


def _residuals_at(twists: np.ndarray, tracks: Sequence[Tracks], lidar_T_cam: Sequence[np.ndarray]) -> np.ndarray:
    """Reprojection residuals (pixels, 2 per track) of every camera's tracks under each of several twists
    (K, 6): (K, 2 per track), a camera's points moved by all K motions in one pass (the numpy reference of
    `_TrackSet.residuals`)."""
    out = []
    for tr, l_c in zip(tracks, lidar_T_cam):
        motions = tr.camera.T_cam_lidar @ se3_exp_many(-twists * tr.dt) @ l_c  # the first frame → the second
        p = tr.points @ motions[:, :3, :3].transpose(0, 2, 1) + motions[:, None, :3, 3]
        z = np.where(p[..., 2] > 1e-3, p[..., 2], 1e-3)
        out.append(((p[..., :2] / z[..., None] - tr.seen) * tr.camera.K[0, 0]).reshape(len(twists), -1))
    return np.concatenate(out, axis=1) if out else np.zeros((len(twists), 0))


@dataclass(frozen=True)
class _TrackSet:
    """Every camera's tracks in flat arrays, for the solver's numba residuals (its finite differences ask for
    seven twists an iteration; numpy's small arrays took 0.44 ms a call, numba 0.045)."""

    points: np.ndarray  # (N, 3) all cameras' tracks, camera by camera
    seen: np.ndarray  # (N, 2)
    starts: np.ndarray  # (C + 1,) where each camera's tracks begin
    dt: np.ndarray  # (C,)
    cam_T_lidar: np.ndarray  # (C, 4, 4)
    lidar_T_cam: np.ndarray  # (C, 4, 4)
    focal: np.ndarray  # (C,)

    @staticmethod
    def of(tracks: Sequence[Tracks]) -> _TrackSet:
        """Of at least one camera's tracks."""
        cam_T_lidar = np.array([t.camera.T_cam_lidar for t in tracks], np.float64)
        return _TrackSet(np.ascontiguousarray(np.vstack([t.points for t in tracks]), np.float64),
                         np.ascontiguousarray(np.vstack([t.seen for t in tracks]), np.float64),
                         np.concatenate([[0], np.cumsum([len(t.points) for t in tracks])]).astype(np.int64),
                         np.array([t.dt for t in tracks], np.float64), cam_T_lidar, np.linalg.inv(cam_T_lidar),
                         np.array([t.camera.K[0, 0] for t in tracks], np.float64))

    def residuals(self, twists: np.ndarray) -> np.ndarray:
        """As `_residuals_at`: (K, 2N)."""
        out = np.empty((len(twists), 2 * len(self.points)))
        _residuals_kernel(np.ascontiguousarray(twists, np.float64), self.points, self.seen, self.starts, self.dt,
                          self.cam_T_lidar, self.lidar_T_cam, self.focal, out)
        return out


@njit(cache=True, nogil=True)
def _residuals_kernel(twists, points, seen, starts, dt, cam_T_lidar, lidar_T_cam, focal, out):
    """Per twist and camera: the motion from the camera's first frame to its second, its tracks' points moved
    by it and projected, their offsets from where they were seen (pixels)."""
    step = np.empty(6)
    motion = np.empty((4, 4))
    for k in range(twists.shape[0]):
        for c in range(len(dt)):
            for i in range(6):
                step[i] = -twists[k, i] * dt[c]
            se3_exp_into(step, motion)
            m = cam_T_lidar[c] @ motion @ lidar_T_cam[c]
            for n in range(starts[c], starts[c + 1]):
                px, py, pz = points[n, 0], points[n, 1], points[n, 2]
                qx = m[0, 0] * px + m[0, 1] * py + m[0, 2] * pz + m[0, 3]
                qy = m[1, 0] * px + m[1, 1] * py + m[1, 2] * pz + m[1, 3]
                qz = m[2, 0] * px + m[2, 1] * py + m[2, 2] * pz + m[2, 3]
                qz = qz if qz > 1e-3 else 1e-3
                out[k, 2 * n] = (qx / qz - seen[n, 0]) * focal[c]
                out[k, 2 * n + 1] = (qy / qz - seen[n, 1]) * focal[c]


def solve_twist(tracks: Sequence[Tracks], guess: np.ndarray, cfg: VisualConfig = VisualConfig(),
                iterations: int = 6) -> VisualMotion | None:
    """The rig's twist that best explains every camera's tracks, from `guess` (e.g. the LiDAR's), with a
    Huber loss and, once settled, the worst residuals cut."""
    tracks = [t for t in tracks if len(t.points)]
    n = sum(len(t.points) for t in tracks)
    if n < cfg.min_tracks:
        return None
    flat = _TrackSet.of(tracks)
    xi = np.asarray(guess, np.float64).copy()
    keep = np.ones(2 * n, bool)
    steps = np.array([1e-4] * 3 + [1e-5] * 3)
    h = np.eye(6)
    for it in range(iterations):
        at = flat.residuals(np.vstack([xi, xi + np.diag(steps)]))  # the twist, then each step off it
        r = at[0]
        if it == iterations // 2:
            keep = np.repeat(np.hypot(r[0::2], r[1::2]) < cfg.reject_px, 2)
            if keep.sum() < 2 * max(cfg.min_tracks, cfg.min_inlier_share * n):
                return None
        jac = ((at[1:] - r) / steps[:, None]).T
        a = np.abs(r)
        w = np.where(a <= cfg.huber_px, 1.0, cfg.huber_px / np.maximum(a, 1e-12)) * keep
        h = jac.T @ (jac * w[:, None])
        try:
            delta = -np.linalg.solve(h + 1e-9 * np.eye(6), jac.T @ (w * r))
        except np.linalg.LinAlgError:
            return None
        xi = xi + delta
        if np.abs(delta[:3]).max() < 1e-6 and np.abs(delta[3:]).max() < 1e-7 and it > iterations // 2:
            break
    r = flat.residuals(xi[None])[0][keep]
    sigma2 = max(float(np.mean(r ** 2)), 0.05 ** 2)
    counts = np.array([len(t.points) for t in tracks], np.float64)
    middle = float(np.average([t.start + 0.5 * t.dt for t in tracks], weights=counts))
    return VisualMotion(xi, h / sigma2, middle, int(keep.sum() // 2), len(tracks), float(np.sqrt(np.mean(r ** 2))))


@dataclass
class VisualOdometry:
    """Per calibrated camera (intrinsics, distortion and mounting known), the last frame's landmarks;
    `motion` tracks them into new frames and solves the rig's twist, `remember` lifts the new frames'
    corners for the next time."""

    cameras: Mapping[str, CameraConfig]
    config: VisualConfig = VisualConfig()

    def __post_init__(self) -> None:
        self.landmarks: dict[str, Landmarks] = {}
        self._grey: dict[str, np.ndarray] = {}
        self._repeats: set[str] = set()
        self._tracked: dict[str, Tracks | None] = {}  # per camera, its frame's tracks (`prepare`, `motion`)
        self._prepared: Mapping[str, CameraFrame] | None = None  # the frames `prepare` tracked
        self._axes = {n: np.linalg.inv(c.T_cam_lidar)[:3, 2] for n, c in self.cameras.items()}  # in the LiDAR frame
        self.chosen: tuple[str, ...] = tuple(self.cameras)
        self.at_rest = False  # the last motion: every chosen camera that sent a frame saw the scene stand still
        self.stands_still = False  # ... and their tracks see every direction (`sure`): the rig's pose can be held

    def choose(self, twist: np.ndarray) -> tuple[str, ...]:
        """The cameras whose tracks say most about a motion `twist` (v, ω): those looking across the
        direction of travel while the rig travels (all of them when that leaves fewer than two), else all."""
        v = np.asarray(twist, np.float64)[:3]
        speed = float(np.linalg.norm(v))
        if speed < self.config.min_travel_m_s:
            return tuple(self.cameras)
        across = tuple(n for n, a in self._axes.items() if abs(float(a @ v)) / speed <= self.config.max_axis_cos)
        return across if len(across) >= 2 else tuple(self.cameras)

    def prepare(self, frames: Mapping[str, CameraFrame], guess: np.ndarray) -> None:
        """Track these frames for the cameras `choose` picks for `guess` (the motion so far) ahead of `motion`:
        tracks need no scan, so they can be found while it registers. `motion` then chooses again with the
        LiDAR's estimate and tracks only a camera the guess left out; the answer is what it would be without."""
        self._forget()
        self._prepared = frames
        self._track(frames, self.choose(guess))

    def motion(self, frames: Mapping[str, CameraFrame], guess: np.ndarray) -> tuple[VisualMotion | None, int]:
        """(the rig's twist from these frames, or None with too few tracks; the number of tracks found),
        from the cameras `choose` picks for the LiDAR's estimate `guess`."""
        if frames is not self._prepared:
            self._forget()
        self._prepared = None
        self.chosen = self.choose(guess)
        self._track(frames, self.chosen)
        work = [name for name, frame in frames.items() if name in self.chosen and frame.image is not None]
        tracks = [t for name in work if (t := self._tracked[name]) is not None]
        found = sum(len(t.points) for t in tracks)
        motion = solve_twist(tracks, guess, self.config)
        self.at_rest = motion is not None and len(tracks) == len(work) and _still(motion, tracks)
        self.stands_still = self.at_rest and motion.sure
        return motion, found

    def _track(self, frames: Mapping[str, CameraFrame], names: Sequence[str]) -> None:
        """Each of these cameras' frame tracked from its landmarks (None: nothing to track from, or the
        camera sent its last picture again), once per set of frames."""
        work = [(name, frame, self.cameras[name]) for name, frame in frames.items()
                if name in names and frame.image is not None and name not in self._tracked]

        def one(item) -> tuple[str, Tracks | None]:
            name, frame, camera = item
            grey = self._grey[name] = frame.grey(self.config.scale)
            last = self.landmarks.get(name)
            if last is None:
                return name, None
            if repeated(last.grey, grey):
                self._repeats.add(name)  # the camera sent its last picture again: it says nothing of motion
                return name, None
            return name, track(last, frame, camera, self.config, grey, self.at_rest)

        self._tracked.update(self._map(one, work))

    def skip_tracking(self, guess: np.ndarray) -> None:
        """This rotation's frames are not tracked (the cameras rest), only remembered: the cameras `choose`
        picks for `guess` lift their corners, from these frames' own grey images."""
        self._forget()
        self.chosen = self.choose(guess)
        self.at_rest = self.stands_still = False

    def _forget(self) -> None:
        """A new set of frames: nothing of the last one's grey images, repeats and tracks carries over."""
        self._grey, self._repeats, self._tracked, self._prepared = {}, set(), {}, None

    def remember(self, frames: Mapping[str, CameraFrame], world_T_lidar_at, world_points: np.ndarray) -> None:
        """Corners of these frames lifted with `world_points` (M, 3) seen from the rig's pose at each frame's
        time (`world_T_lidar_at(t)` → 4×4), for the cameras chosen last; frames of cameras not given (or not
        chosen) keep their old landmarks out, and a repeated frame keeps the landmarks of the picture it
        repeats (and their time)."""
        if self.at_rest:  # the same corners, where they were: carried on to these frames' time, not found again
            for name, frame in frames.items():
                if name in self.landmarks and name in self.chosen:
                    self.landmarks[name] = replace(self.landmarks[name], stamp=frame.stamp)
            return
        work = [(name, frame, self.cameras[name], world_T_lidar_at(frame.stamp)) for name, frame in frames.items()
                if name in self.chosen and frame.image is not None and name not in self._repeats]

        def one(item) -> tuple[str, Landmarks]:
            name, frame, camera, pose = item
            cam_T_world = camera.T_cam_lidar @ np.linalg.inv(pose)
            pts = world_points @ cam_T_world[:3, :3].T + cam_T_world[:3, 3]
            return name, detect(frame, camera, pts, self.config, self._grey.get(name))

        self.landmarks.update(self._map(one, work))
        for name in list(self.landmarks):
            if name not in frames or name not in self.chosen:
                del self.landmarks[name]  # a gap: the next frame of this camera starts afresh

    @staticmethod
    def _map(fn, items: list) -> list:
        """Per camera, in turn (two threads measured no faster: decoding has the other core)."""
        return [fn(i) for i in items]
