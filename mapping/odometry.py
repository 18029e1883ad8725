"""LiDAR odometry with KISS-ICP, tuned for a 16-beam sensor in a 2.4 m corridor, and the trajectory as a
pose function of time (what fusion's motion-aware colouring and the map need).

Settings (measured on a simulated straight walk, DESIGN.md "Mapping"): KISS-ICP's defaults take the voxel
from the maximum range (1 m for 100 m), far too coarse for corridor walls 1.2 m away, and drift 14.6 %
along the corridor; a 0.15 m voxel with ranges 0.3–30 m (the rig itself and the far corridor ends out)
drifts 8.1 %; at most 5 points per voxel (KISS-ICP keeps 20, made for 1 m voxels) drifts less again
(4.1 % against 6.0 % on a 10 s walk) at half the cost per rotation, since each correspondence search scans
27 voxels' points. A corridor constrains every motion but the one along it, so some drift along the axis is
left either way: a corridor-proof odometry is its own stage.

KISS-ICP deskews each rotation to its last point, so a pose is the LiDAR's at the rotation's last point
time; between two rotations the trajectory is interpolated on SE(3) (slerp of the rotation, linear
translation), and past the last one extrapolated with the last motion.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from calib.types import Scan


@dataclass(frozen=True)
class OdometryConfig:
    voxel_size_m: float = 0.15
    min_range_m: float = 0.3
    max_range_m: float = 30.0
    max_points_per_voxel: int = 5
    deskew: bool = True
    max_threads: int = 1  # the other core decodes the frames meanwhile (0: all cores)

    def kiss(self):
        from kiss_icp.config import KISSConfig
        from kiss_icp.config.config import DataConfig, MappingConfig, RegistrationConfig

        return KISSConfig(
            data=DataConfig(max_range=self.max_range_m, min_range=self.min_range_m, deskew=self.deskew),
            mapping=MappingConfig(voxel_size=self.voxel_size_m, max_points_per_voxel=self.max_points_per_voxel),
            registration=RegistrationConfig(max_num_threads=self.max_threads),
        )


def _log_rotation(r: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) → axis × angle (..., 3)."""
    cos = np.clip((np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    w = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1)
    sin = np.sin(angle)
    scale = np.where(sin > 1e-9, angle / (2.0 * np.where(sin > 1e-9, sin, 1.0)), 0.5)
    return w * scale[..., None]


def _exp_rotation(v: np.ndarray) -> np.ndarray:
    """Axis × angle (..., 3) → rotation matrices (..., 3, 3) (Rodrigues)."""
    angle = np.linalg.norm(v, axis=-1)
    safe = np.where(angle > 1e-12, angle, 1.0)
    k = v / safe[..., None]
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(kx)
    cross = np.stack([np.stack([zero, -kz, ky], -1), np.stack([kz, zero, -kx], -1),
                      np.stack([-ky, kx, zero], -1)], -2)
    s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    eye = np.broadcast_to(np.eye(3), cross.shape)
    out = eye + s * cross + (1 - c) * (cross @ cross)
    return np.where((angle > 1e-12)[..., None, None], out, eye)


@dataclass
class Trajectory:
    """Poses (world_T_lidar) at increasing times, as a function of time."""

    times: list[float] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)

    def append(self, t: float, pose: np.ndarray) -> None:
        self.times.append(float(t))
        self.poses.append(np.asarray(pose, np.float64))

    def __len__(self) -> int:
        return len(self.times)

    def __call__(self, t: np.ndarray) -> np.ndarray:
        """world_T_lidar (M, 4, 4) at times `t` (M,)."""
        t = np.atleast_1d(np.asarray(t, np.float64))
        if not self.times:
            return np.broadcast_to(np.eye(4), (len(t), 4, 4)).copy()
        if len(self.times) == 1:
            return np.broadcast_to(self.poses[0], (len(t), 4, 4)).copy()
        times = np.asarray(self.times)
        poses = np.stack(self.poses)
        i = np.clip(np.searchsorted(times, t) - 1, 0, len(times) - 2)  # segment [i, i+1], extrapolated at ends
        t0, t1 = times[i], times[i + 1]
        a = (t - t0) / np.maximum(t1 - t0, 1e-9)
        p0, p1 = poses[i], poses[i + 1]
        rel = np.linalg.inv(p0) @ p1
        out = np.empty((len(t), 4, 4))
        out[:, :3, :3] = p0[:, :3, :3] @ _exp_rotation(_log_rotation(rel[:, :3, :3]) * a[:, None])
        out[:, :3, 3] = p0[:, :3, 3] + a[:, None] * (p1[:, :3, 3] - p0[:, :3, 3])
        out[:, 3] = (0, 0, 0, 1)
        return out

    def transform(self, xyz: np.ndarray, times: np.ndarray | None) -> np.ndarray:
        """Points (N, 3) of the LiDAR frame into the world, each with the pose at its time (the last pose
        for all when `times` is None). Within one segment of the trajectory (a rotation) the rotation is
        expanded to second order about the segment's start: exact to (rotation in 100 ms)³ / 6 × range,
        a fraction of a millimetre even turning at 30°/s."""
        p = np.asarray(xyz, np.float64)
        if times is None or len(self.times) < 2:
            pose = self.poses[-1] if self.poses else np.eye(4)
            return p @ pose[:3, :3].T + pose[:3, 3]
        t = np.asarray(times, np.float64)
        times_all = np.asarray(self.times)
        i = np.clip(np.searchsorted(times_all, t) - 1, 0, len(times_all) - 2)
        if i.min() != i.max():  # points spread over several segments: per-point poses
            poses = self(t)
            return np.einsum("nij,nj->ni", poses[:, :3, :3], p) + poses[:, :3, 3]
        k = int(i[0])
        p0, p1 = self.poses[k], self.poses[k + 1]
        a = (t - self.times[k]) / max(self.times[k + 1] - self.times[k], 1e-9)
        omega = _log_rotation((np.linalg.inv(p0) @ p1)[:3, :3])
        wp = np.cross(omega, p)
        local = p + a[:, None] * wp + (0.5 * a * a)[:, None] * np.cross(omega, wp)
        return local @ p0[:3, :3].T + p0[:3, 3] + a[:, None] * (p1[:3, 3] - p0[:3, 3])

    def motion(self) -> tuple[float, float]:
        """The latest angular rate (rad/s) and speed (m/s): zero before two poses."""
        if len(self.poses) < 2:
            return 0.0, 0.0
        dt = max(self.times[-1] - self.times[-2], 1e-6)
        rel = np.linalg.inv(self.poses[-2]) @ self.poses[-1]
        return float(np.linalg.norm(_log_rotation(rel[:3, :3]))) / dt, float(np.linalg.norm(rel[:3, 3])) / dt

    def length_m(self) -> float:
        if len(self.poses) < 2:
            return 0.0
        xyz = np.stack(self.poses)[:, :3, 3]
        return float(np.linalg.norm(np.diff(xyz, axis=0), axis=1).sum())


class Odometry:
    """KISS-ICP over rotations, keeping the trajectory; `register` reads top to bottom as the algorithm."""

    def __init__(self, config: OdometryConfig = OdometryConfig()) -> None:
        from kiss_icp.kiss_icp import KissICP

        self.config = config
        self.icp = KissICP(config.kiss())
        self.trajectory = Trajectory()

    def register(self, scan: Scan) -> np.ndarray:
        """The LiDAR's pose (world_T_lidar) at the rotation's last point; the trajectory grows by it."""
        if len(scan) == 0:
            pose = self.trajectory.poses[-1] if len(self.trajectory) else np.eye(4)
            self.trajectory.append(scan.stamp, pose)
            return pose
        times = scan.time
        # KISS-ICP copies a C-ordered float64 array in one go, anything else point by point (10 ms a rotation)
        self.icp.register_frame(np.ascontiguousarray(scan.xyz, np.float64), np.ascontiguousarray(times, np.float64))
        pose = np.array(self.icp.last_pose, np.float64)
        self.trajectory.append(float(times.max()), pose)
        return pose

    def world_points(self, scan: Scan) -> np.ndarray:
        """The scan's points in the world frame, each moved with the pose at its own time (deskewed)."""
        return self.trajectory.transform(scan.xyz, scan.time if self.config.deskew else None)
