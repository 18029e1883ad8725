"""Targetless LiDAR–camera calibration of every camera from one capture (DESIGN.md §3, improved).

The capture: the rig still, then moved and turned a little between holds. Per hold, each camera's frames
are averaged into one image and the LiDAR's rotations into one range image (`lidar_motion`, `surfaces`).

1. SfM over all cameras' hold images (`sfm`): camera poses up to scale, feature tracks.
2. Hand–eye (`align.hand_eye`): camera motion (SfM) against LiDAR motion (re-measured KISS-ICP) gives the
   rotation and scale of SfM against the LiDAR; the translation is weak with small turns, so the starting
   rig's camera positions stand in with a 10 cm prior.
3. Registration (`surfaces.align_similarity`): the SfM points onto the first hold's LiDAR surfaces, robust
   point-to-plane with scale; the floor and ceiling as planes beyond the 16-beam LiDAR's ±10° (the only
   horizontal surfaces it sees start 5–6 m out, yet they are what fixes the cameras' height).
4. Bundle adjustment in the LiDAR frame (`lidar_ba`): mountings, intrinsics (principal point included),
   hold poses and points against pixels and LiDAR surfaces, the rig rigid.
5. Checks per camera: reprojection error, points tied to LiDAR surfaces, the share of object points with an
   SfM point near (the paper's correspondence score), and an independent check: the intensity/edge alignment
   of the LiDAR with the camera's own image (`edges`), started from the result, must stay put. A camera
   that fails is refused with the reason and what to record differently.

The paper's cluster steps (Eq. 7's centroid scale, cluster-to-cluster registration) are reported as a
diagnostic only: on a 16-beam LiDAR a cluster's centroid is where two rings cut the object.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .align import camera_centres, hand_eye, metric_poses, rig_poses, sfm_rig_motions
from .camera import brightness, transform_error
from .edges import View, align, image_levels, lidar_points
from .lidar_ba import BAProblem, adjust
from .lidar_motion import Hold
from .objects import Cluster, matched_share, object_clusters
from .rig import CameraConfig, Rig
from .sfm import SfmModel, run_sfm
from .surfaces import Plane, StillView, align_similarity, anchor
from .types import Scan

MIN_HOLDS = 3
MIN_REGISTERED = 2  # images of a camera the SfM must register
MAX_REPROJECTION_PX = 1.0
MIN_ANCHORED = 40  # points seen by a camera that lie on LiDAR surfaces
MAX_EDGE_DISAGREEMENT = (0.3, 0.03)  # degrees, metres: the image alignment may move the result this much
HIGH_EDGE_AGREEMENT = (0.1, 0.01)
MAX_BA_POINTS = 8000
PRIOR_T_SIGMA_M = 0.10


class ExtrinsicError(ValueError):
    """The capture cannot be calibrated; the message says why and what to record differently."""


@dataclass
class HoldCapture:
    """One hold: its LiDAR pose and rotations, and per camera the hold's frames averaged."""

    hold: Hold
    images: dict[str, np.ndarray]
    frames: dict[str, int]


@dataclass
class Capture:
    """Everything calibration takes from a recording."""

    rig: Rig
    scans: list[Scan]
    holds: list[HoldCapture]  # distinct viewpoints; the first is the world
    still: StillView  # the first hold's averaged range image and surfaces
    planes: list[Plane]
    moving_s: float = 0.0  # how long the rig moved between holds
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def cameras(self) -> list[CameraConfig]:
        return [c for c in self.rig.cameras if c.K is not None and c.D is not None]


@dataclass
class CameraResult:
    name: str
    T_cam_lidar: np.ndarray
    K: np.ndarray
    D: np.ndarray
    start: np.ndarray | None
    images: int
    reprojection_px: float
    anchored: int
    object_share: float | None
    image_check: dict  # the alignment check's summary (moved_deg, moved_mm, …)
    confidence: str  # high, medium, low
    problems: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not self.problems

    def moved(self) -> tuple[float, float] | None:
        """(m, deg) from the starting rig's T_cam_lidar."""
        return None if self.start is None else transform_error(self.T_cam_lidar, self.start)

    def summary(self) -> dict:
        moved = self.moved()
        return {"camera": self.name, "passed": self.passed, "confidence": self.confidence,
                "reprojection_px": round(self.reprojection_px, 3), "images": self.images,
                "anchored_points": self.anchored,
                "object_points_matched": None if self.object_share is None else round(self.object_share, 3),
                "image_check": self.image_check,
                "moved_from_start_mm": None if moved is None else round(1000 * moved[0], 1),
                "moved_from_start_deg": None if moved is None else round(moved[1], 3),
                "T_cam_lidar": np.round(self.T_cam_lidar, 8).tolist(),
                "fx_fy_cx_cy": [round(float(v), 3) for v in (self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2])],
                **({"problems": self.problems} if self.problems else {})}


@dataclass
class ExtrinsicResult:
    cameras: dict[str, CameraResult]
    rig: Rig  # the starting rig with every camera that passed updated
    holds: int
    sfm: dict
    hand_eye: dict
    registration: dict
    adjustment: list[dict]
    clusters: int
    refused: list[str]  # cameras the capture could not calibrate at all, with the reason
    seconds: dict[str, float]
    model: SfmModel | None = None
    points_world: np.ndarray | None = None  # the adjusted SfM points (LiDAR frame)

    @property
    def passed(self) -> bool:
        return not self.refused and all(c.passed for c in self.cameras.values())

    def problems(self) -> list[str]:
        return self.refused + [f"{c.name}: {p}" for c in self.cameras.values() for p in c.problems]

    def summary(self) -> dict:
        return {"passed": self.passed, "holds": self.holds, "cameras": [c.summary() for c in self.cameras.values()],
                "refused": self.refused, "sfm": self.sfm, "hand_eye": self.hand_eye,
                "registration": self.registration, "adjustment": self.adjustment, "object_clusters": self.clusters,
                "seconds": {k: round(v, 1) for k, v in self.seconds.items()}}


# --------------------------------------------------------------------------------------- capture checks


def check_capture(capture: Capture) -> None:
    """Refuse a capture that cannot be calibrated: no cameras, dark frames, too few viewpoints."""
    if not capture.cameras:
        raise ExtrinsicError("the rig has no camera with intrinsics (K, D): run `litmap calib intrinsics` first")
    seen = {c.name for h in capture.holds for c in capture.cameras if c.name in h.images}
    if not seen:
        raise ExtrinsicError("no camera frames during the holds: the recording holds no images of the rig's "
                             "cameras while the rig stood still")
    check_dark({cam.name: [brightness(h.images[cam.name]) for h in capture.holds if cam.name in h.images]
                for cam in capture.cameras if cam.name in seen}, capture.rig.fusion.dark_threshold)
    if len(capture.holds) < MIN_HOLDS:
        what = "the rig did not move" if len(capture.holds) <= 1 and capture.moving_s < 0.5 else \
            f"the rig stood still at only {len(capture.holds)} distinct pose{'s' if len(capture.holds) != 1 else ''}"
        raise ExtrinsicError(f"{what}: calibration needs at least {MIN_HOLDS} still poses; record it still for a few "
                             f"seconds, then move it 10–30 cm and turn it 5–15° (tilting it too), holding each pose "
                             f"1 s or more, 4–6 times")


def check_dark(levels: dict[str, list[float]], threshold: float) -> None:
    """Refuse when every camera's frames (mean brightness, per camera) are below the rig's dark threshold:
    the level below which fusion enhances a frame is also where SIFT finds too little to match."""
    dark = {name: max(v) for name, v in levels.items() if v and max(v) < threshold}
    if dark and len(dark) == len([v for v in levels.values() if v]):
        detail = ", ".join(f"{n} {v:.2f}" for n, v in dark.items())
        raise ExtrinsicError(f"every camera's frames are dark (mean brightness {detail}, below {threshold}): "
                             f"image features cannot be matched; record the calibration capture with the lights on")


# ------------------------------------------------------------------------------------------ calibration


def _predicted(capture: Capture) -> dict[tuple[str, int], np.ndarray]:
    out = {}
    for h in capture.holds:
        for cam in capture.cameras:
            if cam.T_cam_lidar is not None and cam.name in h.images:
                out[(cam.name, h.hold.index)] = cam.T_cam_lidar @ np.linalg.inv(h.hold.pose)
    return out


def _ba_problem(model: SfmModel, capture: Capture, g: np.ndarray, cameras: dict[str, CameraConfig]
                ) -> BAProblem:
    base = capture.holds[0].hold.index
    poses = metric_poses(model, g)
    cfl: dict[str, np.ndarray] = {}
    for cam in model.cameras:  # each camera's mounting from its first-hold image, else through its hold pose
        i = model.image(cam, base)
        if i is not None:
            cfl[cam] = poses[i]
    lfw = rig_poses(poses, model.keys, cfl)
    lfw[base] = np.eye(4)
    for cam in model.cameras:
        if cam not in cfl:
            for k, (c, h) in enumerate(model.keys):
                if c == cam and h in lfw:
                    cfl[cam] = poses[k] @ np.linalg.inv(lfw[h])
                    break
    lfw = rig_poses(poses, model.keys, cfl)
    lfw[base] = np.eye(4)
    track = np.bincount(model.obs_point, minlength=len(model.points))
    pts_w = model.points @ g[:3, :3].T + g[:3, 3]
    keep = np.flatnonzero(track >= 3)
    if len(keep) > MAX_BA_POINTS:
        idx, _at, _n = anchor(pts_w[keep], capture.still.surfaces, capture.planes, 0.1)
        anchored = np.zeros(len(keep), bool)
        anchored[idx] = True
        rng = np.random.default_rng(0)
        order = np.concatenate([rng.permutation(np.flatnonzero(anchored)), rng.permutation(np.flatnonzero(~anchored))])
        keep = np.sort(keep[order[:MAX_BA_POINTS]])
    remap = -np.ones(len(model.points), np.int64)
    remap[keep] = np.arange(len(keep))
    o = remap[model.obs_point] >= 0
    holds = {h for _c, h in model.keys}
    return BAProblem({c: cameras[c] for c in model.cameras}, model.keys, remap[model.obs_point[o]],
                     model.obs_image[o], model.obs_uv[o], pts_w[keep], cfl, {h: lfw[h] for h in holds if h in lfw},
                     base, planes=capture.planes)


def _image_check(capture: Capture, cam: CameraConfig, visibility) -> dict:
    """The intensity/edge alignment of the LiDAR with the camera's images at three holds (the first, the
    middle, the last; fewer when there are fewer), started from the result: how far it would move the camera (an
    independent measure of the same thing; one hold's sparse scan alone measures it only to about its
    tolerance on a camera looking down a corridor)."""
    holds = [h for h in capture.holds if cam.name in h.images]
    if not holds:
        return {"skipped": "no image at any hold"}
    picked = sorted({0, len(holds) // 2, len(holds) - 1})
    scans, views = [], []
    for h in (holds[i] for i in picked):
        s = capture.scans[h.hold.scans[len(h.hold.scans) // 2]]
        scans.append(s)
        views.append(View(lidar_points(s.xyz, s.ring, s.azimuth, s.intensity), image_levels(h.images[cam.name])))
    vis = None
    if visibility is not None:
        def vis(t: np.ndarray) -> list[np.ndarray]:
            c = replace(cam, T_cam_lidar=t)
            return [visibility(c, s) for s in scans]
    try:
        # no translation profile: its seven searches took half the check's time, and the verdict reads
        # only how far the alignment moves the camera
        res = align(views, cam, cam.T_cam_lidar, step_deg=0.3, step_cm=1.0, visibility=vis, local=True,
                    profile=False)
    except ValueError as err:
        return {"skipped": str(err)}
    return {**res.summary(), "holds": len(views)}


def calibrate_extrinsics(capture: Capture, workdir: str | Path, refine_intrinsics: bool = True,
                         visibility: Callable[[CameraConfig, Scan], np.ndarray] | None = None,
                         check_images: bool = True, log: Callable[[str], None] | None = None) -> ExtrinsicResult:
    """Steps 1–5 of the module docstring. Raises ExtrinsicError when nothing can be calibrated."""
    say = log or (lambda _m: None)
    check_capture(capture)
    seconds = dict(capture.seconds)
    cams = {c.name: c for c in capture.cameras}
    images = {(name, h.hold.index): img for h in capture.holds for name, img in h.images.items() if name in cams}
    t0 = time.perf_counter()
    say(f"SfM over {len(images)} hold images of {len(cams)} cameras")
    sfm = run_sfm(images, cams, workdir, predicted=_predicted(capture))
    seconds["sfm"] = time.perf_counter() - t0
    model = sfm.best
    refused: list[str] = []
    counts = {n: sum(1 for (c, _h) in images if c == n) for n in cams}
    registered = {n: 0 for n in cams}
    if model is not None:
        for c, _h in model.keys:
            registered[c] += 1
    for n in cams:
        if registered[n] < MIN_REGISTERED:
            refused.append(f"{n}: SfM registered {registered[n]} of its {counts[n]} hold images (need "
                           f"{MIN_REGISTERED}): its view lacks texture, is blurred or dark, or the holds are too "
                           f"far apart; record with more texture in view and smaller moves")
    if model is None or len(model.keys) < MIN_REGISTERED or all(registered[n] < MIN_REGISTERED for n in cams):
        raise ExtrinsicError("SfM registered too few images: " + "; ".join(refused))
    sfm_info = {"images": sfm.images, "registered": len(model.keys), "points": len(model.points),
                "reprojection_px": round(model.reprojection_px, 3), "models": len(sfm.models),
                **{f"{k}_s": round(v, 1) for k, v in sfm.seconds.items() if k != "pairs"},
                "pairs": int(sfm.seconds.get("pairs", 0))}
    # 2. hand–eye
    t0 = time.perf_counter()
    hold_ids = [h.hold.index for h in capture.holds]
    lidar = {h.hold.index: h.hold.pose for h in capture.holds[1:]}
    motions = sfm_rig_motions(model, hold_ids)
    g0, s0, he_info = hand_eye(lidar, motions)
    centres = camera_centres(model, hold_ids[0])
    starts = {n: cams[n].T_lidar_cam[:3, 3] - g0[:3, :3] @ centres[n] for n in centres
              if cams[n].T_cam_lidar is not None}
    if starts:
        g0, s0, he_info = hand_eye(lidar, motions, np.mean(list(starts.values()), axis=0), PRIOR_T_SIGMA_M)
    he_info["scale"] = s0
    # 3. registration
    track = np.bincount(model.obs_point, minlength=len(model.points))
    pts = model.points[track >= 3]
    g1, s1, n_anchor = align_similarity(pts, capture.still.surfaces, capture.planes, g0)
    moved = transform_error(_rigid(g1), _rigid(g0))
    reg = {"anchored": n_anchor, "scale": s1, "moved_from_hand_eye_mm": round(1000 * moved[0], 1),
           "moved_from_hand_eye_deg": round(moved[1], 3)}
    seconds["align"] = time.perf_counter() - t0
    # 4. bundle adjustment
    t0 = time.perf_counter()
    problem = _ba_problem(model, capture, g1, cams)
    say(f"bundle adjustment: {len(problem.points)} points, {len(problem.obs_point)} observations")
    ba = adjust(problem, capture.still.surfaces, refine_intrinsics=refine_intrinsics)
    seconds["adjustment"] = time.perf_counter() - t0
    # 5. checks
    t0 = time.perf_counter()
    still = capture.still
    clusters: list[Cluster] = object_clusters(still.points, still.normals, capture.planes)
    pts_all = model.points @ g1[:3, :3].T + g1[:3, 3]
    results: dict[str, CameraResult] = {}
    updated = []
    o_cam = np.array([c for c, _h in problem.keys])[problem.obs_image]
    anch_idx, _a, _n = anchor(ba.points, still.surfaces, capture.planes, 0.02)
    anchored_set = np.zeros(len(ba.points), bool)
    anchored_set[anch_idx] = True
    for cam in capture.cameras:
        if cam.name not in ba.cam_from_lidar:
            updated.append(cam)
            continue
        k, d = ba.intrinsics[cam.name] if refine_intrinsics else (cam.K, cam.D)
        new = replace(cam, K=k, D=d, T_cam_lidar=ba.cam_from_lidar[cam.name])
        seen = np.unique(problem.obs_point[o_cam == cam.name])
        n_anch = int(anchored_set[seen].sum())
        share = matched_share(_in_view(clusters, new), pts_all)
        check = _image_check(capture, new, visibility) if check_images else {"skipped": "not asked for"}
        problems = []
        rep = ba.reprojection_px[cam.name]
        if rep > MAX_REPROJECTION_PX:
            problems.append(f"reprojection error {rep:.2f} px (limit {MAX_REPROJECTION_PX}): features do not fit "
                            f"one rigid rig; keep the cameras fixed and the rig still during holds")
        if n_anch < MIN_ANCHORED:
            problems.append(f"only {n_anch} of its SfM points lie on surfaces the LiDAR saw (need {MIN_ANCHORED}): "
                            f"point the camera at walls and objects within 5 m, inside the LiDAR's ±10°")
        moved_deg = check.get("moved_deg")
        moved_m = check.get("moved_mm", 0.0) / 1000.0 if moved_deg is not None else None
        if moved_deg is not None and (moved_deg > MAX_EDGE_DISAGREEMENT[0] or moved_m > MAX_EDGE_DISAGREEMENT[1]):
            problems.append(f"the camera's own image disagrees: aligning LiDAR intensity and edges with it moves the "
                            f"camera {moved_deg:.2f}° / {1000 * moved_m:.0f} mm; record with well-lit, textured "
                            f"surfaces near the rig")
        confidence = "low" if problems else (
            "high" if moved_deg is not None and moved_deg <= HIGH_EDGE_AGREEMENT[0]
            and moved_m <= HIGH_EDGE_AGREEMENT[1] and rep <= 0.6 and n_anch >= 4 * MIN_ANCHORED else "medium")
        results[cam.name] = CameraResult(cam.name, new.T_cam_lidar, k, d, cam.T_cam_lidar,
                                         int(sum(1 for c, _h in model.keys if c == cam.name)), rep, n_anch, share,
                                         check, confidence, problems)
        updated.append(new if not problems else cam)
    seconds["checks"] = time.perf_counter() - t0
    rig = replace(capture.rig, cameras=tuple(next((u for u in updated if u.name == c.name), c)
                                             for c in capture.rig.cameras))
    return ExtrinsicResult(results, rig, len(capture.holds), sfm_info, he_info, reg, ba.rounds, len(clusters), refused,
                           seconds, model, ba.points)


def _rigid(g: np.ndarray) -> np.ndarray:
    out = g.copy()
    out[:3, :3] /= np.cbrt(np.linalg.det(g[:3, :3]))
    return out


def _in_view(clusters: list[Cluster], cam: CameraConfig) -> list[Cluster]:
    """The clusters (or their parts) in front of the camera and inside its image."""
    from .edges import project_points

    out = []
    for c in clusters:
        _uv, inside = project_points(c.points, cam.T_cam_lidar, cam)
        if inside.sum() >= 10:
            out.append(Cluster(c.points[inside]))
    return out
