"""How the rig moved during a calibration capture: LiDAR odometry, the holds, and each hold's pose.

KISS-ICP gives every rotation's pose (metric, robust to the rig's moves). On a 16-beam LiDAR in a corridor
its point-to-point matching misses pitch, roll and height (see `surfaces`) and its steps jitter by 1–6 cm
while the rig stands still, so every step is measured again point-to-plane with range-image normals from
KISS-ICP's guess (about 1 mm and 0.01° of jitter when still); holds are where those steps stand still,
and each hold's pose is finally measured against the first hold directly.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from .camera import rotation_angle_deg
from .surfaces import SurfaceMap, align_point_to_plane, ring_normals, still_surfaces
from .types import Scan

STILL_SPEED_M_S = 0.02  # slower than this (and STILL_TURN_DEG_S) between rotations is standing still
STILL_TURN_DEG_S = 0.3
MIN_HOLD_S = 0.5
MIN_MOVE_M = 0.03  # a hold this far (or MIN_TURN_DEG) from every other is a new viewpoint
MIN_TURN_DEG = 1.5


@dataclass
class Hold:
    """A stretch of rotations where the rig stood still."""

    index: int
    t0: float  # first and last scan stamps of the hold (host s)
    t1: float
    scans: list[int]  # indices into the recording's scans
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))  # world_T_lidar; world = the first hold
    match_share: float = 1.0  # share of the hold's points on the first hold's surfaces after alignment

    @property
    def duration(self) -> float:
        return self.t1 - self.t0


def odometry(scans: Sequence[Scan], voxel_m: float = 0.2) -> np.ndarray:
    """(N, 4, 4) world_T_lidar of every scan (world = the first scan) by KISS-ICP, deskewing with the
    points' own times."""
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    config = KISSConfig()
    config.data.max_range, config.data.min_range, config.data.deskew = 100.0, 0.3, True
    config.mapping.voxel_size = voxel_m
    kiss = KissICP(config)
    poses = np.empty((len(scans), 4, 4))
    for k, scan in enumerate(scans):
        t = scan.time
        span = float(t.max() - t.min()) if len(t) else 0.0
        kiss.register_frame(scan.xyz.astype(np.float64), (t - t.min()) / span if span > 0 else np.zeros(len(t)))
        poses[k] = kiss.last_pose
    return poses


def scan_steps(scans: Sequence[Scan], guess: np.ndarray, sample: int = 4000, progress=None,
               workers: int | None = None) -> np.ndarray:
    """(N, 4, 4) world_T_lidar chained from each step between consecutive rotations measured point-to-plane
    (range-image normals), starting from the step of `guess` (e.g. KISS-ICP's poses). The steps do not
    depend on each other, so `workers` threads (default: the cores, at most 2) measure them side by side —
    the KD-tree queries, most of a step's time, release the GIL — and the result is the one-thread one."""
    rng = np.random.default_rng(0)
    picks = [None] + [rng.choice(len(s.xyz), sample, replace=False) if len(s.xyz) > sample else None
                      for s in scans[1:]]  # drawn in order, as one thread would

    def step(k: int) -> np.ndarray:
        prev = scans[k - 1]
        surface = SurfaceMap.build(prev.xyz, ring_normals(prev.xyz, prev.ring, prev.azimuth))
        src = scans[k].xyz.astype(np.float64)
        if picks[k] is not None:
            src = src[picks[k]]
        found, _s, _share = align_point_to_plane(src, surface, np.linalg.inv(guess[k - 1]) @ guess[k],
                                                 gaps=(0.3, 0.1, 0.05), iterations=15)
        if progress is not None:
            progress(1)
        return found

    poses = np.empty((len(scans), 4, 4))
    poses[0] = np.eye(4)
    if progress is not None and len(scans):
        progress(1)
    n = min(2, os.cpu_count() or 1) if workers is None else max(1, workers)
    if n > 1 and len(scans) > 2:
        with ThreadPoolExecutor(max_workers=n, thread_name_prefix="litmap-steps") as pool:
            steps = list(pool.map(step, range(1, len(scans))))
    else:
        steps = [step(k) for k in range(1, len(scans))]
    for k, found in enumerate(steps, start=1):
        poses[k] = poses[k - 1] @ found
    return poses


def find_holds(stamps: np.ndarray, poses: np.ndarray, min_hold_s: float = MIN_HOLD_S) -> list[Hold]:
    """Stretches of at least `min_hold_s` where consecutive rotations moved less than the still limits."""
    n = len(stamps)
    if n < 2:
        return []
    still = np.zeros(n, bool)
    for k in range(1, n):
        dt = max(float(stamps[k] - stamps[k - 1]), 1e-3)
        delta = np.linalg.inv(poses[k - 1]) @ poses[k]
        still[k] = (np.linalg.norm(delta[:3, 3]) / dt < STILL_SPEED_M_S
                    and rotation_angle_deg(delta[:3, :3]) / dt < STILL_TURN_DEG_S)
    holds, k = [], 1
    while k < n:
        if not still[k]:
            k += 1
            continue
        j = k
        while j + 1 < n and still[j + 1]:
            j += 1
        idx = list(range(k - 1, j + 1))  # the rotation before the first still step is still too
        if stamps[idx[-1]] - stamps[idx[0]] >= min_hold_s:
            holds.append(Hold(len(holds), float(stamps[idx[0]]), float(stamps[idx[-1]]), idx,
                              poses[idx[len(idx) // 2]].copy()))
        k = j + 1
    return holds


def distinct(holds: list[Hold]) -> list[Hold]:
    """Holds that are new viewpoints: a hold within MIN_MOVE_M and MIN_TURN_DEG of an earlier one is
    merged into it (the rig came back)."""
    out: list[Hold] = []
    for h in holds:
        same = [o for o in out if np.linalg.norm(np.linalg.inv(o.pose)[:3] @ np.append(h.pose[:3, 3], 1)) < MIN_MOVE_M
                and rotation_angle_deg(o.pose[:3, :3].T @ h.pose[:3, :3]) < MIN_TURN_DEG]
        if same:
            continue
        out.append(Hold(len(out), h.t0, h.t1, h.scans, h.pose, h.match_share))
    return out


def hold_points(scans: Sequence[Scan], hold: Hold, max_rotations: int | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(xyz, ring, azimuth, intensity) of a hold's rotations (all, or `max_rotations` spread over it)."""
    picks = hold.scans
    if max_rotations is not None and len(picks) > max_rotations:
        picks = [picks[i] for i in np.linspace(0, len(picks) - 1, max_rotations).round().astype(int)]
    ss = [scans[k] for k in picks]
    return (np.concatenate([s.xyz for s in ss]), np.concatenate([s.ring for s in ss]),
            np.concatenate([s.azimuth for s in ss]), np.concatenate([s.intensity for s in ss]))


def hold_surfaces(scans: Sequence[Scan], hold: Hold) -> SurfaceMap:
    """The surfaces the LiDAR saw during a hold (its rotations averaged, local planes fitted)."""
    xyz, ring, az, _i = hold_points(scans, hold)
    return still_surfaces(xyz, ring, az)


def refine_hold_poses(scans: Sequence[Scan], holds: list[Hold], base: SurfaceMap, sample: int = 8000) -> None:
    """Each hold's pose re-measured against the first hold's surfaces `base` (point-to-plane, Tukey weights,
    the floor and ceiling included), in place; the first hold becomes the world (identity)."""
    base_inv = np.linalg.inv(holds[0].pose)
    holds[0].pose = np.eye(4)
    rng = np.random.default_rng(0)
    for h in holds[1:]:
        src, _r, _a, _i = hold_points(scans, h, max_rotations=2)
        src = src.astype(np.float64)
        if len(src) > sample:
            src = src[rng.choice(len(src), sample, replace=False)]
        pose, _s, share = align_point_to_plane(src, base, base_inv @ h.pose, gaps=(0.3, 0.15, 0.08, 0.05),
                                               iterations=15)
        h.pose, h.match_share = pose, share
