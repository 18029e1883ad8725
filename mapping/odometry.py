"""LiDAR odometry with KISS-ICP, tuned for a 16-beam sensor in a 2.4 m corridor, and the trajectory as a
pose function of time (what fusion's motion-aware colouring and the map need).

Settings (measured on a simulated straight walk, DESIGN.md "Mapping"): KISS-ICP's defaults take the voxel
from the maximum range (1 m for 100 m), far too coarse for corridor walls 1.2 m away, and drift 14.6 %
along the corridor; a 0.15 m voxel with ranges 0.3–30 m (the rig itself and the far corridor ends out)
drifts 8.1 %; at most 5 points per voxel (KISS-ICP keeps 20, made for 1 m voxels) drifts less again
(4.1 % against 6.0 % on a 10 s walk) at half the cost per rotation, since each correspondence search scans
27 voxels' points. A corridor constrains every motion but the one along it, so drift along the axis is left
either way (4.1 % on the 10 s walk, all of it along the corridor).

So the cameras step in where the scan is degenerate (`degeneracy`): each rotation, after KISS-ICP's own
registration, the rig's motion from the cameras' tracks (`visual`; while the rig travels, those looking
across its direction of travel) replaces the LiDAR's along the
translation directions and about the rotation axes the scan does not hold (the corridor's axis and the
vertical; pitch and roll, while the heading stays the LiDAR's). The fused pose, not the LiDAR's, then goes
into KISS-ICP's map, its motion model and its adaptive threshold, so the map stays consistent with the
trajectory and the next rotation's guess (and deskewing) starts from the right motion, from rest too.
With too few tracks (dark, blurred or missing frames) the pose is the LiDAR's alone, and the step says so.
While turning faster than 15°/s pitch and roll stay the LiDAR's: motion blur, rolling shutter and the
frames' lag behind the rotation make the cameras' angular rates least sure exactly then.

Where the cameras see the scene stand still (`VisualOdometry.stands_still`: every camera tracked, their
tracks sure of every direction of the rig's motion), the rig stood still and its pose is held, in every
direction: at rest KISS-ICP's answer wanders by millimetres a rotation (on the still evaluation scene
2–24 mm, 13 mm in 4 s), the cameras' by a tenth of one. While it stands, the next rotation's scan is not
registered unless the cameras see it move (`begin`), or once a second as a check: registering the same
scene again tells nothing, and it is half the replay's work on a still rig.

KISS-ICP deskews each rotation to its last point, so a pose is the LiDAR's at the rotation's last point
time; between two rotations the trajectory is interpolated on SE(3) (slerp of the rotation, linear
translation), and past the last one extrapolated with the last motion.
"""

from __future__ import annotations

import bisect
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit

from calib.rig import CameraConfig
from calib.types import CameraFrame, Scan

from .degeneracy import Constraints
from .lie import exp_rotation, log_rotation, se3_exp, se3_log
from .registration import LidarRegistration, RegistrationProcess
from .visual import VisualConfig, VisualMotion, VisualOdometry


@dataclass(frozen=True)
class OdometryConfig:
    voxel_size_m: float = 0.15
    min_range_m: float = 0.3
    max_range_m: float = 30.0
    max_points_per_voxel: int = 5
    deskew: bool = True
    # KISS-ICP's threads: 0 = all cores. It holds the interpreter lock while it registers, so a second core
    # would mostly idle beside it; frames decode meanwhile in OpenCV, which does not hold it (151 → 115 ms
    # per scan on two cores, the whole replay of a walk 0.45× → 0.59× real time)
    max_threads: int = 0
    # While the cameras settle the open directions (they did on the last rotation), KISS-ICP's registration
    # stops after this many iterations: along a corridor's axis its Gauss–Newton creeps on for dozens more
    # (36 → 13 ms a rotation on the field walk) towards an answer the cameras then replace. Where they do not
    # step in after all, the registration goes on from there with KISS-ICP's own budget.
    icp_iterations_with_cameras: int = 8
    cameras: bool = True  # the cameras' motion where the scan is degenerate (when frames are given)
    visual: VisualConfig = field(default_factory=VisualConfig)
    max_visual_sigma_m: float = 0.01  # the cameras' motion is taken when this sure along the open direction
    max_turn_rate_rad_s: float = 0.26  # turning faster (15°/s), pitch and roll stay the LiDAR's
    max_acceleration_m_s2: float = 3.0  # a pushed trolley: bumps reach 0.6 m/s², starting and stopping less
    # After this many rotations in a row without the cameras' help (too few tracks, or tracks that disagree
    # or mislead: dark webcams, a fast turn's blur), the cameras rest: their frames are tracked again after
    # `camera_retry_every` rotations, then after twice as many each time they fail, up to `camera_retry_max`
    # (the rotation before a try lifts corners for it), until they help again. Trying every rotation cost
    # the field 0.5 lx walk 30–40 ms a rotation for nothing; every fifth, 13 ms.
    camera_rest_after: int = 5
    camera_retry_every: int = 5
    camera_retry_max: int = 40
    # While the cameras hold a standing rig's pose, its scan still registers every this many rotations, and a
    # registration that moved it further than KISS-ICP wanders at rest (2–24 mm a rotation on the still
    # evaluation scene) ends the hold: a scene that moves with the rig, or frames frozen by a camera, would
    # otherwise hold it while it travels
    hold_check_every: int = 10
    hold_check_m: float = 0.05
    hold_check_rad: float = 0.01

    def registration_process(self) -> RegistrationProcess:
        """KISS-ICP's own process for these settings, started now, for an `Odometry` made later."""
        return RegistrationProcess(self.kiss(), self.icp_iterations_with_cameras)

    def kiss(self):
        from kiss_icp.config import KISSConfig
        from kiss_icp.config.config import DataConfig, MappingConfig, RegistrationConfig

        return KISSConfig(
            data=DataConfig(max_range=self.max_range_m, min_range=self.min_range_m, deskew=self.deskew),
            mapping=MappingConfig(voxel_size=self.voxel_size_m, max_points_per_voxel=self.max_points_per_voxel),
            registration=RegistrationConfig(max_num_threads=self.max_threads),
        )


def cameras_wanted(unhelped: int, config: OdometryConfig) -> str:
    """"track" the frames, "rest" (the cameras have not helped for `unhelped` rotations), or "remember" only
    (lift corners for the try on the next rotation): the schedule `OdometryConfig.camera_rest_after` sets."""
    c = config
    if unhelped < c.camera_rest_after:
        return "track"
    at, gap = c.camera_rest_after + c.camera_retry_every - 1, c.camera_retry_every  # the first try
    while at < unhelped:
        gap = min(2 * gap, c.camera_retry_max)
        at += gap
    return "track" if at == unhelped else "remember" if at == unhelped + 1 else "rest"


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

    def since(self, t: float) -> Trajectory:
        """The poses from the segment holding time `t` on, as they are now: for work on the latest rotation
        that runs while the trajectory grows, and asks about times from `t` on only (it gets the same
        answers as from the whole trajectory at this moment)."""
        first = max(bisect.bisect_left(self.times, float(t)) - 1, 0)
        return Trajectory(self.times[first:], self.poses[first:])

    def __call__(self, t: np.ndarray) -> np.ndarray:
        """world_T_lidar (M, 4, 4) at times `t` (M,)."""
        t = np.atleast_1d(np.asarray(t, np.float64))
        if not self.times:
            return np.broadcast_to(np.eye(4), (len(t), 4, 4)).copy()
        if len(self.times) == 1:
            return np.broadcast_to(self.poses[0], (len(t), 4, 4)).copy()
        # only the span of poses `t` falls in is stacked: an hour's trajectory is asked about its last seconds
        lo = max(bisect.bisect_left(self.times, float(t.min())) - 1, 0)
        hi = min(max(bisect.bisect_left(self.times, float(t.max())) + 1, lo + 2), len(self.times))
        lo = min(lo, hi - 2)
        times = np.asarray(self.times[lo:hi])
        poses = np.stack(self.poses[lo:hi])
        i = np.clip(np.searchsorted(times, t) - 1, 0, len(times) - 2)  # segment [i, i+1], extrapolated at ends
        t0, t1 = times[i], times[i + 1]
        a = (t - t0) / np.maximum(t1 - t0, 1e-9)
        p0, p1 = poses[i], poses[i + 1]
        rel = np.linalg.inv(p0) @ p1
        out = np.empty((len(t), 4, 4))
        out[:, :3, :3] = p0[:, :3, :3] @ exp_rotation(log_rotation(rel[:, :3, :3]) * a[:, None])
        out[:, :3, 3] = p0[:, :3, 3] + a[:, None] * (p1[:, :3, 3] - p0[:, :3, 3])
        out[:, 3] = (0, 0, 0, 1)
        return out

    def transform(self, xyz: np.ndarray, times: np.ndarray | None, backend: str = "numba") -> np.ndarray:
        """Points (N, 3) of the LiDAR frame into the world, each with the pose at its time (the last pose
        for all when `times` is None). Within one segment of the trajectory (a rotation) the rotation is
        expanded to second order about the segment's start: exact to (rotation in 100 ms)³ / 6 × range,
        a fraction of a millimetre even turning at 30°/s. That path is a numba pass (`_segment_points`;
        `backend="numpy"` is its reference): 0.35 against 2.4 ms a rotation."""
        p = np.asarray(xyz, np.float64)
        if times is None or len(self.times) < 2:
            pose = self.poses[-1] if self.poses else np.eye(4)
            return p @ pose[:3, :3].T + pose[:3, 3]
        t = np.asarray(times, np.float64)
        last = len(self.times) - 2
        first_seg = min(max(bisect.bisect_left(self.times, float(t.min())) - 1, 0), last)
        if min(max(bisect.bisect_left(self.times, float(t.max())) - 1, 0), last) != first_seg:
            poses = self(t)  # points spread over several segments: per-point poses
            return np.einsum("nij,nj->ni", poses[:, :3, :3], p) + poses[:, :3, 3]
        k = first_seg
        p0, p1 = self.poses[k], self.poses[k + 1]
        a = (t - self.times[k]) / max(self.times[k + 1] - self.times[k], 1e-9)
        omega = log_rotation((np.linalg.inv(p0) @ p1)[:3, :3])
        move = p1[:3, 3] - p0[:3, 3]
        if backend == "numba":
            out = np.empty((len(p), 3))
            _segment_points(np.ascontiguousarray(p), np.ascontiguousarray(a), omega, np.ascontiguousarray(p0),
                            move, out)
            return out
        wp = np.cross(omega, p)
        local = p + a[:, None] * wp + (0.5 * a * a)[:, None] * np.cross(omega, wp)
        return local @ p0[:3, :3].T + p0[:3, 3] + a[:, None] * move

    def motion(self) -> tuple[float, float]:
        """The latest angular rate (rad/s) and speed (m/s): zero before two poses."""
        if len(self.poses) < 2:
            return 0.0, 0.0
        dt = max(self.times[-1] - self.times[-2], 1e-6)
        rel = np.linalg.inv(self.poses[-2]) @ self.poses[-1]
        return float(np.linalg.norm(log_rotation(rel[:3, :3]))) / dt, float(np.linalg.norm(rel[:3, 3])) / dt

    def length_m(self) -> float:
        if len(self.poses) < 2:
            return 0.0
        xyz = np.stack(self.poses)[:, :3, 3]
        return float(np.linalg.norm(np.diff(xyz, axis=0), axis=1).sum())


@njit(cache=True, nogil=True)
def _segment_points(xyz, a, omega, p0, move, out):
    """`Trajectory.transform` within one segment, point by point: p + a ω×p + a²/2 ω×(ω×p), turned and moved
    by the segment's start pose `p0`, plus `a` of the segment's translation `move`."""
    ox, oy, oz = omega[0], omega[1], omega[2]
    for i in range(xyz.shape[0]):
        x, y, z = xyz[i, 0], xyz[i, 1], xyz[i, 2]
        wx, wy, wz = oy * z - oz * y, oz * x - ox * z, ox * y - oy * x
        h = 0.5 * a[i] * a[i]
        lx = x + a[i] * wx + h * (oy * wz - oz * wy)
        ly = y + a[i] * wy + h * (oz * wx - ox * wz)
        lz = z + a[i] * wz + h * (ox * wy - oy * wx)
        for r in range(3):
            out[i, r] = p0[r, 0] * lx + p0[r, 1] * ly + p0[r, 2] * lz + p0[r, 3] + a[i] * move[r]


@dataclass(frozen=True)
class OdometryStep:
    """How one rotation's pose was found: what the scan constrains, whether the cameras stepped in (and
    if not, why), and how far they moved the LiDAR's answer."""

    constraints: Constraints  # a held step's: the last registered scan's (its own was not registered)
    source: str  # "lidar" or "lidar+cameras"
    tracks: int = 0
    reason: str = ""  # why the cameras did not step in
    correction_m: float = 0.0
    correction_rad: float = 0.0
    held: bool = False  # the cameras saw the rig stand still: the last pose, kept

    def line(self) -> str:
        if self.source == "lidar":
            return f"LiDAR alone: {self.reason}" if self.reason else "LiDAR alone"
        if self.held:
            return f"cameras ({self.tracks} tracks): the rig stands still, the pose held"
        return (f"LiDAR + cameras ({self.tracks} tracks): {self.constraints.describe()}, "
                f"moved {self.correction_m * 1e3:.1f} mm and {np.degrees(self.correction_rad):.2f}°")


class Odometry:
    """KISS-ICP over rotations, and where a scan leaves a direction unconstrained (a corridor's axis), the
    cameras' motion in that direction; the trajectory keeps the result. `register` reads top to bottom as
    the algorithm: KISS-ICP's own steps, with the fused pose (not the LiDAR's) going into its map and its
    motion model, so that the map stays consistent with the trajectory and the next guess starts right
    (but for a hold's check that finds the rig moved: its scan goes into the map where the LiDAR saw it, while
    the trajectory keeps the rotations held until that answer came in)."""

    def __init__(self, config: OdometryConfig = OdometryConfig(), cameras: Sequence[CameraConfig] = (),
                 own_process: bool = False, registration: RegistrationProcess | None = None) -> None:
        """`own_process`: KISS-ICP registers in a process of its own (`registration`), so that `begin` returns
        at once and the caller's other work runs meanwhile; the poses are the same. `registration`: that
        process, started beforehand (`registration_process`; its interpreter takes ~0.7 s to start)."""
        self.config = config
        self.own_process = own_process or registration is not None
        self.registration = registration or (config.registration_process() if self.own_process else
                                             LidarRegistration(config.kiss(), config.icp_iterations_with_cameras))
        self.trajectory = Trajectory()
        usable = {c.name: c for c in cameras if c.calibrated}
        self.visual = VisualOdometry(usable, config.visual) if config.cameras and usable else None
        self.step: OdometryStep | None = None  # the last rotation's
        self._world: tuple[Scan, np.ndarray] | None = None  # the last scan's world points (the map wants them too)
        self._last_motion: VisualMotion | None = None  # the cameras' motion of the last rotation, if any
        self._begun: tuple[Scan, bool] | None = None  # the scan registering, and whether quickly
        self._seen: tuple[Scan, Mapping[str, CameraFrame]] | None = None  # the last frames the cameras tracked
        self._unhelped = 0  # rotations in a row the cameras were asked and did not help
        self._deferred = False  # the begun scan's registration waits for the cameras' word (`begin`)
        self._checking = False  # the begun scan registers as a check of a hold (`begin`)
        # the pose held at a check whose answer is not taken yet, and whether the check registered quickly
        self._check: tuple[np.ndarray, bool] | None = None
        self._hold_ended = False  # a check found the rig moved: the next scan registers whatever the cameras say
        self._held_for = 0  # rotations in a row the cameras held the pose without a registration

    @property
    def grey_scale(self) -> float | None:
        """The scale the cameras track frames in grey at (where frames decode, that grey can be made beside the
        decode: `RecordingStreams.grey_scale`); None without cameras."""
        return self.visual.config.scale if self.visual is not None else None

    def register(self, scan: Scan, frames: Callable[[], Mapping[str, CameraFrame]] | None = None) -> np.ndarray:
        """The LiDAR's pose (world_T_lidar) at the rotation's last point; the trajectory grows by it.
        `frames` gives the rotation's camera frames when `finish` asks for them (so that they can decode
        while the scan registers; with the registration in its own process the frames' corners are tracked
        while it runs too). The three steps, for callers with work to do between them: `begin`,
        `finish`, `remember`."""
        self.begin(scan)
        pose = self.finish(frames)
        self.remember()
        return pose

    def begin(self, scan: Scan) -> None:
        """KISS-ICP's registration of `scan` starts (and, in its own process, runs on while this returns).
        While the cameras settle the open directions (they did on the last rotation) it stops after a few
        iterations (see the config); a run of rotations without them is KISS-ICP's own, rotation for rotation.
        While the cameras hold a standing rig's pose it does not start: `finish` asks them first, and the
        scan registers only if they see the rig move, or as a check (`hold_check_every`). Nothing waits for
        a check while the cameras still see the rig stand: its answer is taken here once it is in (a
        rotation or two on) or before any other scan registers, and one that saw the LiDAR move ends the
        hold then."""
        if self._check is not None and (self.registration.ready() or not self._holding(scan)
                                        or self._held_for + 1 >= self.config.hold_check_every):
            self._settle_check()
        quick = self.visual is not None and self.step is not None and self.step.source == "lidar+cameras"
        holding = self._holding(scan)
        self._hold_ended = False
        self._deferred = holding and self._held_for + 1 < self.config.hold_check_every
        self._checking = holding and not self._deferred
        if len(scan) and not self._deferred:  # (a check's answer is its pose: `_settle_check`)
            self.registration.begin(scan.xyz, scan.time, quick, constraints=not self._checking)
        self._begun = (scan, quick)

    def _holding(self, scan: Scan) -> bool:
        """Whether the cameras hold the pose going into `scan` (it then registers only as a check)."""
        return len(scan) > 0 and self.step is not None and self.step.held and not self._hold_ended

    def _settle_check(self) -> None:
        """A check's answer: its scan goes into KISS-ICP's map where the rig was held, or where the LiDAR put
        it if that is further than KISS-ICP wanders at rest (then the hold ends)."""
        (held, quick), self._check = self._check, None
        aligned = self.registration.result()
        moved = not _within_wander(np.linalg.inv(held) @ aligned.pose, self.config)
        if moved and quick:  # the cameras' word no longer stands: KISS-ICP's whole registration
            self.registration.commit(self.registration.refine(aligned.pose))
        else:
            self.registration.commit(aligned.pose if moved else held)
        self._hold_ended = moved

    def finish(self, frames: Callable[[], Mapping[str, CameraFrame]] | None = None) -> np.ndarray:
        """The begun scan's pose: the LiDAR's, with the cameras' motion along what it leaves open; the last
        pose where the cameras see the rig stand still."""
        (scan, quick), self._begun = self._begun, None
        deferred, self._deferred = self._deferred, False
        checking, self._checking = self._checking, False
        if len(scan) == 0:
            pose = self.trajectory.poses[-1] if len(self.trajectory) else np.eye(4)
            return self._step(scan.stamp, pose, OdometryStep(Constraints(np.zeros(3), np.eye(3), 0), "lidar",
                                                             reason="empty scan"))
        t = float(np.max(scan.time))
        asked = frames is not None and self.visual is not None
        wanted = cameras_wanted(self._unhelped, self.config) if asked else "track"
        seen = frames() if asked and wanted != "rest" else {}
        if deferred or checking:  # (after a held step the cameras are asked: they helped, so `wanted` is "track")
            held = self._held(seen, t) if seen else None
            if held is not None:  # still standing: the last pose, and no registration (or a check's, unwaited)
                self._held_for = 0 if checking else self._held_for + 1
                if checking:
                    self._check = (held[0], quick)
                return self._step(t, *held, seen=seen, scan=scan)
            if deferred:
                if self._check is not None:  # (a check's answer goes into KISS-ICP's map first)
                    self._settle_check()
                self.registration.begin(scan.xyz, scan.time, quick)  # it moved: the scan registers after all
            # (its frames are tracked again against the LiDAR's answer: once, as the rig starts)
        elif wanted == "track" and seen and len(self.trajectory) and self.own_process:
            self.visual.prepare(seen, self._steady_twist())  # tracked while KISS-ICP registers
        self._held_for = 0
        aligned = self.registration.result()
        if aligned.constraints is None:  # a check whose rotation was not held after all: the scan's whole answer
            aligned = replace(aligned, constraints=self.registration.constraints())
        if wanted == "track":
            pose, step = self._with_cameras(aligned.pose, aligned.constraints, seen, t)
        else:  # resting: the LiDAR's pose; on the rotation before a retry, its frames' corners for that retry
            self._last_motion = None
            if wanted == "remember":
                self.visual.skip_tracking(self._twist(aligned.pose, t))
            pose, step = aligned.pose, OdometryStep(aligned.constraints, "lidar", reason=self._resting(
                "corners found for a try on the next rotation" if wanted == "remember" else ""))
        if quick and step.source == "lidar":  # the cameras did not step in: KISS-ICP's whole registration
            pose = self.registration.refine(aligned.pose)
        if asked and step.reason != "first rotation":
            self._unhelped = 0 if step.source == "lidar+cameras" else self._unhelped + 1
        self.registration.commit(pose)
        return self._step(t, pose, step, seen=seen, scan=scan)

    def _step(self, t: float, pose: np.ndarray, step: OdometryStep, seen: Mapping[str, CameraFrame] | None = None,
              scan: Scan | None = None) -> np.ndarray:
        """The rotation's pose and step kept, with the frames the cameras tracked (for `remember`)."""
        self.trajectory.append(t, pose)
        self.step = step
        self._seen = (scan, seen) if seen else None
        return pose

    def _held(self, frames: Mapping[str, CameraFrame], t: float) -> tuple[np.ndarray, OdometryStep] | None:
        """(the last pose, its step) when the cameras still see the rig stand still; else None, as if not
        asked (the frames are judged again against the LiDAR's answer)."""
        last_motion = self._last_motion
        pose, step = self._with_cameras(self.trajectory.poses[-1], self.step.constraints, frames, t)
        if step.held:
            return pose, step
        self._last_motion = last_motion
        return None

    def _resting(self, then: str = "") -> str:
        return f"cameras resting: {self._unhelped} rotations without their help" + (f"; {then}" if then else "")

    def _twist(self, pose: np.ndarray, t: float) -> np.ndarray:
        """The rig's twist (v, ω) from the last pose to `pose` at time `t`."""
        if not len(self.trajectory):
            return np.zeros(6)
        dt = max(t - self.trajectory.times[-1], 1e-3)
        return se3_log(np.linalg.inv(self.trajectory.poses[-1]) @ pose) / dt

    def remember(self) -> None:
        """The cameras' corners of the last finished rotation's frames, lifted with its scan, for the next
        rotation's tracks (a caller may do this while the next scan registers)."""
        if self._seen is not None:
            (scan, seen), self._seen = self._seen, None
            self.visual.remember(seen, lambda t: self.trajectory(np.array([t]))[0], self.world_points(scan))

    def close(self) -> None:
        self.registration.close()

    def _steady_twist(self) -> np.ndarray:
        """The last rotation's twist: the motion so far, before the LiDAR's answer (zero before two poses)."""
        poses, times = self.trajectory.poses, self.trajectory.times
        if len(poses) < 2:
            return np.zeros(6)
        return se3_log(np.linalg.inv(poses[-2]) @ poses[-1]) / max(times[-1] - times[-2], 1e-3)

    def _with_cameras(self, lidar_pose: np.ndarray, constraints: Constraints, frames: Mapping[str, CameraFrame],
                      t: float) -> tuple[np.ndarray, OdometryStep]:
        """The LiDAR's pose, with the cameras' motion taken along the directions the scan leaves open."""
        if self.visual is None:
            return lidar_pose, OdometryStep(constraints, "lidar", reason="no cameras")
        if not len(self.trajectory):
            return lidar_pose, OdometryStep(constraints, "lidar", reason="first rotation")
        previous = self.trajectory.poses[-1]
        t0 = self.trajectory.times[-1]
        dt = max(t - t0, 1e-3)
        lidar_delta = np.linalg.inv(previous) @ lidar_pose
        motion, found = self.visual.motion(frames, self._twist(lidar_pose, t))
        last, self._last_motion = self._last_motion, None
        if motion is None:
            few = "too few" if found < self.visual.config.min_tracks else "too few agreeing on one motion"
            return lidar_pose, OdometryStep(constraints, "lidar", found, f"{found} tracks, {few}")
        if len(self.trajectory) >= 2:  # a trolley does not jump; a garbled frame's motion would
            last_delta = np.linalg.inv(self.trajectory.poses[-2]) @ previous
            speed = last_delta[:3, 3] / max(t0 - self.trajectory.times[-2], 1e-3)
            jump = float(np.linalg.norm(motion.twist[:3] - speed))
            if jump > self.config.max_acceleration_m_s2 * dt:
                return lidar_pose, OdometryStep(constraints, "lidar", motion.tracks,
                                                f"camera motion implausible (speed changed {jump:.2f} m/s)")
        self._last_motion = motion
        # the cameras saw the scene stand still, sure of every direction: so did the rig, whatever the scan
        # says, unless it moved the rig further than KISS-ICP wanders at rest (a registered scan's test; a
        # held rig's periodic check is judged in `_settle_check`)
        if self.visual.stands_still and _within_wander(lidar_delta, self.config):
            return previous, OdometryStep(constraints, "lidar+cameras", motion.tracks, held=True)
        open_, turn = constraints.degenerate, constraints.degenerate_rotation
        if open_.shape[1] == 0 and turn.shape[1] == 0:
            return lidar_pose, OdometryStep(constraints, "lidar", motion.tracks, "the scan constrains every direction")
        sigma = max((motion.translation_sigma(open_[:, i], dt) for i in range(open_.shape[1])), default=0.0)
        if sigma > self.config.max_visual_sigma_m:
            return lidar_pose, OdometryStep(constraints, "lidar", motion.tracks,
                                            f"camera motion uncertain ({sigma * 1e3:.1f} mm)")
        if last is not None:  # the frames' intervals lie before the rotation's: on with the change since, over the lag
            lag = 0.5 * (t0 + t) - motion.time
            motion = replace(motion, twist=motion.twist + (motion.twist - last.twist) * (lag / dt))
        lidar_turn = log_rotation(lidar_delta[:3, :3])
        turned = lidar_turn.copy()
        if np.linalg.norm(lidar_turn) / dt < self.config.max_turn_rate_rad_s:
            turned += turn @ (turn.T @ (motion.twist[3:] * dt - lidar_turn))
        visual_t = se3_exp(motion.given_rotation(turned / dt) * dt)[:3, 3]  # the cameras' move had it turned so
        shift = open_ @ (open_.T @ (visual_t - lidar_delta[:3, 3]))
        fused = np.eye(4)
        fused[:3, :3] = exp_rotation(turned)
        fused[:3, 3] = lidar_delta[:3, 3] + shift
        return previous @ fused, OdometryStep(constraints, "lidar+cameras", motion.tracks,
                                              correction_m=float(np.linalg.norm(shift)),
                                              correction_rad=float(np.linalg.norm(turned - lidar_turn)))

    def world_points(self, scan: Scan) -> np.ndarray:
        """The scan's points in the world frame, each moved with the pose at its own time (deskewed); the
        last registered scan's are kept (the cameras' landmarks and then the map take them)."""
        if self._world is not None and self._world[0] is scan:
            return self._world[1]
        world = self.trajectory.transform(scan.xyz, scan.time if self.config.deskew else None)
        self._world = (scan, world)
        return world


def _within_wander(delta: np.ndarray, config: OdometryConfig) -> bool:
    """Whether the LiDAR's move over a rotation is within what its registration wanders by at rest."""
    return (float(np.linalg.norm(delta[:3, 3])) <= config.hold_check_m
            and float(np.linalg.norm(log_rotation(delta[:3, :3]))) <= config.hold_check_rad)
