"""Colouring a LiDAR rotation with the rig's cameras: the paper's Algorithm 1 with better choices.

Per camera, points are projected through that camera's own lens model (no image is undistorted), kept
when in front, inside the radius where the distortion polynomial is valid (beyond it a point far outside
the view folds back into the image) and inside the image. A depth buffer of the projected points marks
points hidden behind a nearer surface (the cameras sit off the LiDAR's axis, so they see around objects
differently), which are left uncoloured rather than painted with the foreground. A point several cameras
see takes its colour from the best view (nearest the image centre, sharpest frame). The colour is the
mean of the 3×3 pixels around the projection, colour-corrected and exposure-normalised (`FrameColour`).

A moving rig is handled with an optional pose function: each point is projected from where the LiDAR was
when it fired into where the camera was at the frame's time.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from calib.camera import max_valid_radius, rescaled_pixels
from calib.lidar_models import SensorModel
from calib.rig import CameraConfig
from calib.types import CameraFrame, ColouredScan, Scan

from . import kernels
from .colour import DECODE_LUT, ENCODE_LUT, TABLE_STEPS, FrameColour, correct_means
from .parallel import run_all, split_range, workers_for
from .surface import RingGeometry, ring_geometry, ring_order

PoseFn = Callable[[np.ndarray], np.ndarray]  # times (M,) s → world_T_lidar (M, 4, 4)
EDGE_WIDEN_RANGE_M = 3.0


@dataclass(frozen=True)
class ColouriseOptions:
    """How visibility and motion are handled (the rig's fusion settings hold the sync ones)."""

    beam_spacing_deg: tuple[float, float] = (0.2, 1.33)  # horizontal, vertical: a point stands for this patch
    cell_px: float = 2.0  # depth-buffer cell
    edge_footprint: float = 2.0  # along its ring, a silhouette point's footprint spans this many firing steps
    occlusion: bool = True
    abs_tolerance_m: float = 0.10  # a point is hidden when this much (plus rel × range) behind the nearest
    rel_tolerance: float = 0.03
    motion_segments: int = 16  # with a pose function: piecewise-constant motion over the rotation
    snap_to_surface: bool = True  # sample the surface nearest each point (`surface.py`), not the noisy point
    snap_half_window: int = 6
    # chroma from a 3 × 3 grid of pixels 5 px apart, luma from the 3×3 box, and no channel moved more than
    # `chroma_limit` levels from the box's colour: webcam chroma carries demosaic false colour and JPEG's
    # 4:2:0 blocks a few levels strong, which this averages away, while a photo's real colour detail, far
    # stronger, moves by the limit at most. `chroma_taps=()` is the plain 3×3 mean.
    chroma_taps: tuple[int, ...] = (-5, 0, 5)
    chroma_limit: float = 3.0

    @staticmethod
    def for_model(model: SensorModel, rpm: float = 600.0, **kw) -> ColouriseOptions:
        """Beam spacing of a Velodyne model: firing cycle × spin rate, and the median gap between rings."""
        horizontal = model.firing_cycle_us * 1e-6 * 360.0 * rpm / 60.0
        vertical = float(np.median(np.diff(np.sort(model.vert_angles_deg))))
        return ColouriseOptions(beam_spacing_deg=(horizontal, vertical), **kw)


@dataclass
class ColourStats:
    """Where every point of a rotation ended up; the four shares add up to one."""

    points: int
    coloured: int
    blind: int  # in no camera's view
    occluded: int  # in view, but hidden behind a nearer surface from every camera that has it in view
    no_frame: int  # visible only to cameras without a usable frame for this rotation
    per_camera: dict[str, int]

    def share(self, what: str) -> float:
        return getattr(self, what) / self.points if self.points else 0.0


def options_for_scan(scan: Scan, model: SensorModel | None = None, **kw) -> ColouriseOptions:
    """Beam spacing measured from a scan: the median azimuth step along a ring (the spin rate as it was,
    whatever the rig file says) and the median gap between the rings' elevations (the model's table when
    given)."""
    order, _ = ring_order(scan.ring)
    ring, az = scan.ring[order], scan.azimuth[order].astype(np.int64)
    steps = np.diff(az)[ring[1:] == ring[:-1]] * 0.01
    steps = steps[(steps > 0) & (steps < 5)]
    horizontal = float(np.median(steps)) if len(steps) else 0.2
    if model is not None:
        vertical = float(np.median(np.diff(np.sort(model.vert_angles_deg))))
    else:
        xyz = scan.xyz.astype(np.float64)
        elev = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
        centres = np.sort([np.median(elev[scan.ring == r]) for r in np.unique(scan.ring)])
        vertical = float(np.median(np.diff(centres))) if len(centres) > 1 else 2.0
    return ColouriseOptions(beam_spacing_deg=(horizontal, vertical), **kw)


@dataclass
class CameraView:
    """Where a scan's points land in one camera: pixel, range, in view, visible (not hidden behind a
    nearer surface); one entry per point of the scan."""

    u: np.ndarray
    v: np.ndarray
    rng: np.ndarray
    in_view: np.ndarray
    visible: np.ndarray


@dataclass
class _Seen:
    """The points one camera has in view, compactly (as the kernels write them): point `index[j]` lands at
    (u[j], v[j]), `rng[j]` from the camera, hidden behind a nearer surface unless `visible[j]`."""

    index: np.ndarray
    u: np.ndarray
    v: np.ndarray
    rng: np.ndarray
    visible: np.ndarray


def _intrinsics(camera: CameraConfig) -> tuple[np.ndarray, np.ndarray, bool, float]:
    """The kernel's view of a lens (cached: finding the valid radius scans the distortion polynomial)."""
    key = _lens_key(camera)
    hit = _LENSES.get(key)
    if hit is None:
        hit = _LENSES[key] = _lens(camera)
    return hit


_LENSES: dict[tuple, tuple[np.ndarray, np.ndarray, bool, float]] = {}


def _lens(camera: CameraConfig) -> tuple[np.ndarray, np.ndarray, bool, float]:
    k = camera.K
    intr = np.array([k[0, 0], k[0, 1], k[0, 2], k[1, 1], k[1, 2]], np.float64)
    d = np.zeros(8)
    coeffs = np.asarray(camera.D if camera.D is not None else np.zeros(5), np.float64).ravel()
    fisheye = camera.model == "fisheye"
    if fisheye:
        d[[0, 1, 4, 5]] = coeffs[:4]  # k1..k4 in the slots the kernel reads (k1, k2, k3, k4)
    else:
        d[: len(coeffs)] = coeffs[:8]
    return intr, d, fisheye, max_valid_radius(coeffs, camera.model)


def _image_edge_rays(camera: CameraConfig) -> np.ndarray:
    """(M, 3) rays (x, y, 1) in the camera frame along the edge of what lands in the image, within the lens's
    valid radius (cached per lens and size): per direction round the principal ray, the furthest of 1,000
    radii out to the valid radius that still projects inside, one radius step further out. Forward
    projection only, so a strong lens needs no inversion."""
    key = _lens_key(camera)
    hit = _EDGE_RAYS.get(key)
    if hit is None:
        import cv2

        from calib.camera import project

        _intr, _d, _fisheye, r_max = _intrinsics(camera)
        phi = np.radians(np.arange(0.0, 360.0, 1.0))
        radii = np.linspace(0.0, r_max, 1001)[1:]
        xy = np.stack([np.cos(phi)[:, None] * radii, np.sin(phi)[:, None] * radii], -1).reshape(-1, 2)
        uv = project(np.column_stack([xy, np.ones(len(xy))]),
                     camera.K, np.asarray(camera.D if camera.D is not None else np.zeros(5), np.float64), camera.model)
        inside = ((uv[:, 0] >= -0.5) & (uv[:, 1] >= -0.5) & (uv[:, 0] < camera.width - 0.5)
                  & (uv[:, 1] < camera.height - 0.5)).reshape(len(phi), len(radii))
        step = radii[0]
        edge = np.where(inside.any(1), (len(radii) - np.argmax(inside[:, ::-1], axis=1)) * step + step, 0.0)
        edge = np.minimum(edge, r_max)
        xy = np.column_stack([np.cos(phi) * edge, np.sin(phi) * edge])
        # an azimuth is extreme at a corner of the convex hull: the lines of one azimuth meet in one point
        hull = cv2.convexHull(xy.astype(np.float32)).reshape(-1, 2).astype(np.float64)
        hit = _EDGE_RAYS[key] = np.column_stack([hull, np.ones(len(hull))])
    return hit


def _lens_key(camera: CameraConfig) -> tuple:
    return (camera.K.tobytes(), None if camera.D is None else np.asarray(camera.D, np.float64).tobytes(),
            camera.model, camera.width, camera.height)


_EDGE_RAYS: dict[tuple, np.ndarray] = {}
WEDGE_MARGIN_DEG = 1.0  # the wedge is this much wider each side than the image's sampled edge
WEDGE_MAX_DEG = 170.0  # an image wider than this in azimuth (a fisheye, a camera looking up) is not culled


def camera_wedges(camera: CameraConfig, transforms: np.ndarray) -> np.ndarray | None:
    """(S, 6) per segment transform: the camera centre's horizontal position in the LiDAR frame and the two
    horizontal directions from it that bound every ray landing in the image, `WEDGE_MARGIN_DEG` wider,
    so that `kernels.project` skips the points outside (two thirds of a scan for a 90° camera) before
    projecting them; None where the image's rays span too wide an azimuth for a wedge (kept: a still rig
    asks the same every rotation)."""
    key = (_lens_key(camera), transforms.tobytes())
    if key in _WEDGES:
        return _WEDGES[key]
    if len(_WEDGES) > 64:
        _WEDGES.clear()
    _WEDGES[key] = found = _camera_wedges(camera, transforms)
    return found


_WEDGES: dict[tuple, np.ndarray | None] = {}


def _camera_wedges(camera: CameraConfig, transforms: np.ndarray) -> np.ndarray | None:
    rays = _image_edge_rays(camera)
    r = np.asarray(transforms[:, :, :3], np.float64)  # (S, 3, 3) camera from LiDAR
    lidar = np.einsum("mj,sjk->smk", rays, r)[..., :2]  # the rays' horizontal directions in the LiDAR frame
    axis = r[:, 2, :2]  # the optical axis's
    norm = np.linalg.norm(axis, axis=1)
    if (norm < 0.3).any():
        return None
    axis = axis / norm[:, None]
    ax, ay = axis[:, 0:1], axis[:, 1:2]
    theta = np.arctan2(ax * lidar[..., 1] - ay * lidar[..., 0], ax * lidar[..., 0] + ay * lidar[..., 1])
    margin = math.radians(WEDGE_MARGIN_DEG)
    lo, hi = theta.min(1) - margin, theta.max(1) + margin
    if (hi - lo).max() >= math.radians(WEDGE_MAX_DEG):
        return None
    centre = -np.einsum("sjk,sj->sk", r, np.asarray(transforms[:, :, 3], np.float64))[:, :2]

    def turned(angle: np.ndarray) -> np.ndarray:
        c, s_ = np.cos(angle), np.sin(angle)
        return np.column_stack([axis[:, 0] * c - axis[:, 1] * s_, axis[:, 0] * s_ + axis[:, 1] * c])

    return np.ascontiguousarray(np.column_stack([centre, turned(lo), turned(hi)]))


def camera_transforms(camera: CameraConfig, times: np.ndarray, frame_time: float | None, poses: PoseFn | None,
                      segments: int) -> tuple[np.ndarray, np.ndarray]:
    """(S, 3, 4) LiDAR→camera transforms and each point's segment: one transform for a still rig, else the
    camera at `frame_time` seeing each segment of the rotation from where the LiDAR was then."""
    return rig_transforms([camera], times, [frame_time], poses, segments)[0]


def rig_transforms(cameras: Sequence[CameraConfig], times: np.ndarray, frame_times: Sequence[float | None],
                   poses: PoseFn | None, segments: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """`camera_transforms` of several cameras over one rotation, the pose function asked once for the
    segments' centres and every frame's time (each ask interpolates the trajectory: four asks cost 2 ms)."""
    n = len(times)
    moving = poses is not None and n > 0 and any(t is not None for t in frame_times)
    still = [(np.asarray(c.T_cam_lidar, np.float64)[None, :3, :].copy(), np.zeros(n, np.int32)) for c in cameras]
    if not moving:
        return still
    t0, t1 = float(times.min()), float(times.max())
    span = max(t1 - t0, 1e-9)
    centres = t0 + (np.arange(segments) + 0.5) * span / segments
    asked = [t for t in frame_times if t is not None]
    world = poses(np.append(centres, asked))
    seg = np.clip(((times - t0) * (segments / span)).astype(np.int32), 0, segments - 1)
    out, k = [], segments
    for camera, frame_time, fixed in zip(cameras, frame_times, still):
        if frame_time is None:
            out.append(fixed)
            continue
        transforms = np.asarray(camera.T_cam_lidar, np.float64) @ np.linalg.inv(world[k]) @ world[:segments]
        out.append((np.ascontiguousarray(transforms[:, :3, :]), seg))
        k += 1
    return out


def _view(xyz: np.ndarray, slack: np.ndarray, widen: np.ndarray, camera: CameraConfig,
          transforms: np.ndarray, seg: np.ndarray, opts: ColouriseOptions, backend: str, in_view: np.ndarray,
          any_visible: np.ndarray) -> _Seen:
    """One camera's view of the points, marking those it has in view and those it sees in the two masks."""
    n = len(xyz)
    intr, d, fisheye, r_max = _intrinsics(camera)
    f = 0.5 * (camera.K[0, 0] + camera.K[1, 1])
    half_w = 0.5 * math.radians(opts.beam_spacing_deg[0]) * f  # half a beam spacing each way
    half_h = 0.5 * math.radians(opts.beam_spacing_deg[1]) * f
    shape = (int(math.ceil(camera.width / opts.cell_px)), int(math.ceil(camera.height / opts.cell_px)))
    if backend == "numba":
        idx = np.empty(n, np.int32)
        u, v, rng, scale = (np.empty(n, np.float32) for _ in range(4))
        wedges = camera_wedges(camera, transforms)
        m = kernels.project(xyz, seg, transforms, intr, d, fisheye, r_max, camera.width, camera.height,
                            _NO_WEDGES if wedges is None else wedges, idx, u, v, rng, scale)
        idx, u, v, rng, scale = idx[:m], u[:m], v[:m], rng[:m], scale[:m]
        buf = _NO_BUFFER
        if opts.occlusion:
            buf = _depth_buffer(shape)
            kernels.splat_min_range(idx, u, v, rng, scale, widen, opts.cell_px, half_w, half_h, buf)
        vis = np.empty(m, np.bool_)
        kernels.visible(idx, u, v, rng, slack, opts.cell_px, buf, opts.abs_tolerance_m, opts.rel_tolerance, vis,
                        in_view, any_visible)
    else:
        idx, u, v, rng, scale = project_numpy(xyz, seg, transforms, intr, d, fisheye, r_max, camera.width,
                                              camera.height)
        buf = (splat_min_range_numpy(idx, u, v, rng, scale, widen, opts.cell_px, half_w, half_h, shape)
               if opts.occlusion else None)
        vis = visible_numpy(idx, u, v, rng, slack, opts.cell_px, buf, opts.abs_tolerance_m, opts.rel_tolerance,
                            in_view, any_visible)
    return _Seen(idx, u, v, rng, vis)


_NO_BUFFER = np.zeros((0, 0), np.float32)
_BUFFERS = threading.local()


def _depth_buffer(shape: tuple[int, int]) -> np.ndarray:
    """A depth buffer of `shape` filled with +inf, reused per thread (a fresh 1 MB array per camera and
    rotation costs its page faults every time)."""
    cache = getattr(_BUFFERS, "by_shape", None)
    if cache is None:
        cache = _BUFFERS.by_shape = {}
    buf = cache.get(shape)
    if buf is None:
        buf = cache[shape] = np.empty(shape, np.float32)
    buf.fill(np.inf)
    return buf


def depth_slack(geometry: RingGeometry, edge_footprint: float, backend: str = "numba", workers: int = 1
                ) -> tuple[np.ndarray, np.ndarray]:
    """(slack, widen) of every point. Slack: how much nearer than the point its own surface may come within
    a footprint (m): two firing steps along its ring (a footprint and a depth-buffer cell), or one ring
    step, whichever is larger; a wall seen edge-on or a floor seen at a grazing angle then never hides
    itself, while a separate nearer object (whose edge only one neighbour touches) still does. Widen: the
    footprint along the ring, `edge_footprint` at the depth edges of near objects (where a camera's offset
    from the LiDAR moves a silhouette by many pixels), else 1."""
    if backend != "numba":
        return depth_slack_numpy(geometry, edge_footprint)
    n = len(geometry.snapped)
    slack, widen = np.empty(n, np.float32), np.empty(n, np.float32)
    g = geometry
    run_all(lambda ab: kernels.depth_slack(
        g.snapped[ab[0]:ab[1]], g.edge[ab[0]:ab[1]], g.along[ab[0]:ab[1]], g.across[ab[0]:ab[1]],
        np.float32(edge_footprint), np.float32(EDGE_WIDEN_RANGE_M ** 2), slack[ab[0]:ab[1]], widen[ab[0]:ab[1]]),
        split_range(n, workers), workers)
    return slack, widen


def depth_slack_numpy(geometry: RingGeometry, edge_footprint: float) -> tuple[np.ndarray, np.ndarray]:
    """The reference of `kernels.depth_slack`."""
    p = geometry.snapped
    near = np.einsum("ij,ij->i", p, p) < np.float32(EDGE_WIDEN_RANGE_M ** 2)
    widen = np.where(geometry.edge & near, np.float32(edge_footprint), np.float32(1.0)).astype(np.float32)
    return np.maximum(2.0 * geometry.along, geometry.across), widen


@dataclass
class _RingOrdered:
    """A scan's points sorted ring by ring in firing order, as every kernel here walks them: neighbouring
    points project to neighbouring pixels, and the ring pass needs no gathers."""

    order: np.ndarray  # scan index of each sorted point
    xyz: np.ndarray
    time: np.ndarray
    geometry: RingGeometry


def _ring_ordered(scan: Scan, options: ColouriseOptions, backend: str, workers: int = 1) -> _RingOrdered:
    order, starts = ring_order(scan.ring) if len(scan) else (np.zeros(0, np.int64), np.zeros(1, np.int64))
    src = np.asarray(scan.xyz, np.float32)
    if backend == "numba":
        xyz = np.empty((len(order), 3), np.float32)
        azimuth, times, ring = (np.empty_like(a) for a in (scan.azimuth, scan.time, scan.ring))
        run_all(lambda ab: kernels.to_ring_order(order[ab[0]:ab[1]], src, scan.azimuth, scan.time, scan.ring,
                                                 xyz[ab[0]:ab[1]], azimuth[ab[0]:ab[1]], times[ab[0]:ab[1]],
                                                 ring[ab[0]:ab[1]]), split_range(len(order), workers), workers)
        geometry = ring_geometry(xyz, ring, azimuth, snap=options.snap_to_surface,
                                 half_window=options.snap_half_window, sorted_starts=starts, workers=workers)
    else:  # the references work in scan order
        xyz, times = src[order], scan.time[order]
        g = ring_geometry(scan.xyz, scan.ring, scan.azimuth, snap=options.snap_to_surface,
                          half_window=options.snap_half_window, backend=backend)
        geometry = RingGeometry(g.snapped[order], g.along[order], g.across[order], g.edge[order])
    return _RingOrdered(order, xyz, times, geometry)


@dataclass
class ScanViews:
    """Every camera's view of one scan in ring order (`None` for a camera not placed), and the two masks over
    the points: in view of some camera, seen by some camera. What `colourise` finds before it compares the
    cameras, and what the replay's overlap balance reads first (`scan_views` once, both given it)."""

    ordered: _RingOrdered
    cameras: tuple[str, ...]
    seen: list[_Seen]
    in_view: np.ndarray
    any_visible: np.ndarray

    def view(self, name: str) -> CameraView:
        """Camera `name`'s view in the scan's own order."""
        seen, n = self.seen[self.cameras.index(name)], len(self.ordered.order)
        at = self.ordered.order[seen.index]  # scan index of each entry
        u, v, rng = (np.zeros(n, np.float32) for _ in range(3))
        u[at], v[at], rng[at] = seen.u, seen.v, seen.rng
        shown, visible = np.zeros(n, bool), np.zeros(n, bool)
        shown[at], visible[at] = True, seen.visible
        return CameraView(u, v, rng, shown, visible)


def scan_views(scan: Scan, cameras: Sequence[CameraConfig], options: ColouriseOptions = ColouriseOptions(),
               frame_times: Sequence[float | None] | None = None, poses: PoseFn | None = None,
               backend: str = "numba", workers: int = 1) -> ScanViews:
    """Each camera's view of a scan, the ring pass shared (`workers` threads share the rings and the cameras;
    the result does not depend on it)."""
    n = len(scan)
    ordered = _ring_ordered(scan, options, backend, workers)  # everything below is in ring order
    slack, widen = depth_slack(ordered.geometry, options.edge_footprint, backend, workers)
    placed = rig_transforms(cameras, ordered.time, frame_times or [None] * len(cameras), poses,
                            options.motion_segments)
    in_view, any_visible = np.zeros(n, bool), np.zeros(n, bool)  # (each camera's view only adds to them)
    seen = run_all(lambda cp: _view(ordered.geometry.snapped, slack, widen, cp[0], cp[1][0], cp[1][1], options,
                                    backend, in_view, any_visible), list(zip(cameras, placed)), workers)
    return ScanViews(ordered, tuple(c.name for c in cameras), seen, in_view, any_visible)


def camera_view(scan: Scan, camera: CameraConfig, options: ColouriseOptions = ColouriseOptions(),
                frame_time: float | None = None, poses: PoseFn | None = None, backend: str = "numba") -> CameraView:
    """One camera's view of a scan, as `colourise` computes it (for overlays and checks)."""
    return camera_views(scan, [camera], options, [frame_time], poses, backend)[0]


def camera_views(scan: Scan, cameras: Sequence[CameraConfig], options: ColouriseOptions = ColouriseOptions(),
                 frame_times: Sequence[float | None] | None = None, poses: PoseFn | None = None,
                 backend: str = "numba") -> list[CameraView]:
    """Each camera's view of a scan (`camera_view`) in the scan's own order, the ring pass shared."""
    views = scan_views(scan, cameras, options, frame_times, poses, backend)
    return [views.view(c.name) for c in cameras]


def sharpness_weight(frame: CameraFrame, threshold: float) -> float:
    """A sharper frame wins an overlap: score / (score + threshold), 0.5 at the blur threshold."""
    if frame.sharpness is None or threshold <= 0:
        return 1.0
    return float(frame.sharpness / (frame.sharpness + threshold))


def frame_stamps(cameras: Sequence[CameraConfig], frames: Mapping[str, CameraFrame]) -> list[float | None]:
    """Each camera's frame time (None without a frame): where `scan_views` places the cameras."""
    return [f.stamp if (f := frames.get(c.name)) is not None else None for c in cameras]


def colourise(scan: Scan, cameras: Sequence[CameraConfig], frames: Mapping[str, CameraFrame], *,
              colour: Mapping[str, FrameColour] | None = None, poses: PoseFn | None = None,
              options: ColouriseOptions = ColouriseOptions(), blur_threshold: float = 150.0,
              backend: str = "numba", workers: int | None = None,
              views: ScanViews | None = None) -> tuple[ColouredScan, ColourStats]:
    """Colour `scan` with the cameras' `frames` (by camera name; a camera without one leaves its points
    uncoloured and counted). Cameras without intrinsics or mounting are skipped. `workers`: threads that
    share the rings and the cameras (`parallel.workers_for`: one for a rotation, every core for a frame of
    60,000 points or more); the result does not depend on it. `views`: the cameras' views already found
    (`scan_views` of the calibrated cameras at these frames' stamps), so that they are not found again."""
    n = len(scan)
    workers = workers_for(n, workers) if backend == "numba" else 1
    cams = [c for c in cameras if c.calibrated]
    names = tuple(c.name for c in cams)
    best_score = np.full(n, -1.0, np.float32)
    best_camera = np.full(n, -1, np.int8)
    best_u, best_v = np.empty(n, np.float32), np.empty(n, np.float32)  # where the winning camera sees it
    taps = tuple(int(t) for t in options.chroma_taps) or None
    if views is None:  # each camera's view on its own, then the best view per point in camera order
        views = scan_views(scan, cams, options, frame_stamps(cams, frames), poses, backend, workers)
    elif views.cameras != names:
        raise ValueError(f"views of {views.cameras} given to colour with {names}")
    ordered, in_view, any_visible = views.ordered, views.in_view, views.any_visible
    weights = [-1.0 if (f := frames.get(c.name)) is None else sharpness_weight(f, blur_threshold) for c in cams]
    compete = kernels.compete if backend == "numba" else compete_numpy

    def best_views(ab: tuple[int, int]) -> None:  # points ab[0]..ab[1]: their entries, camera by camera
        for i, (cam, seen) in enumerate(zip(cams, views.seen)):
            j0, j1 = np.searchsorted(seen.index, ab) if workers > 1 else (0, len(seen.index))
            compete(seen.index[j0:j1], seen.u[j0:j1], seen.v[j0:j1], seen.visible[j0:j1], float(cam.K[0, 2]),
                    float(cam.K[1, 2]), 0.5 * cam.width, 0.5 * cam.height, weights[i], i, best_score, best_camera,
                    best_u, best_v)

    run_all(best_views, split_range(n, workers), workers)
    rgb_r = np.zeros((n, 3), np.uint8)

    def sample_camera(i: int) -> int:  # each camera writes only the rows of the points it won
        cam = cams[i]
        idx = np.flatnonzero(best_camera == i)
        if len(idx):
            fc = (colour or {}).get(cam.name) or FrameColour.for_camera(cam)
            _sample(frames[cam.name], best_u, best_v, idx, taps, float(options.chroma_limit), fc, backend, rgb_r)
        return len(idx)

    per_camera = dict(zip(names, run_all(sample_camera, range(len(cams)), workers)))
    order = ordered.order  # back to the scan's own order
    rgb, camera_of, coloured, occluded, score = (np.empty_like(a) for a in (rgb_r, best_camera, in_view, in_view,
                                                                            best_score))
    back = kernels.to_scan_order if backend == "numba" else to_scan_order_numpy
    counts = run_all(lambda ab: back(order[ab[0]:ab[1]], rgb_r[ab[0]:ab[1]], best_camera[ab[0]:ab[1]],
                                     best_score[ab[0]:ab[1]], in_view[ab[0]:ab[1]], any_visible[ab[0]:ab[1]], rgb,
                                     camera_of, coloured, occluded, score), split_range(n, workers), workers)
    stats = ColourStats(n, *(int(sum(c)) for c in zip(*counts)), per_camera)
    return ColouredScan(scan, rgb, coloured, camera_of, occluded, names, score), stats


def _sample(frame: CameraFrame, u: np.ndarray, v: np.ndarray, idx: np.ndarray, taps: tuple[int, ...] | None,
            chroma_limit: float, fc: FrameColour, backend: str, out: np.ndarray) -> None:
    """The colours of points `idx` into rows `idx` of `out` (N, 3) uint8; `u`, `v` are the camera's pixels,
    `taps` the chroma grid's offsets in them (None for the box alone). A frame smaller than its camera
    (`CameraFrame.scale`) is read where they land in it, with the grid's offsets scaled (half away from
    zero: 5 px of the camera are 3 of a half-size frame); its 3 × 3 box covers as many of its pixels."""
    image = frame.image
    if frame.scale != 1.0:
        s = float(frame.scale)
        u, v = (_scaled_at(w, idx, s) for w in (u, v))
        taps = None if taps is None else tuple(int(math.copysign(math.floor(abs(t) * s + 0.5), t)) for t in taps)
    if image.ndim == 2:
        image = image[:, :, None].repeat(3, axis=2)  # greyscale cameras give grey colours
    affine = np.ascontiguousarray(fc.affine, np.float64)
    mode = (kernels.SAMPLE_PLAIN if fc.plain else kernels.SAMPLE_TABLES if fc.per_channel
            else kernels.SAMPLE_AFFINE)
    tables = fc.tables if mode == kernels.SAMPLE_TABLES else _NO_TABLES
    if backend == "numba":
        kernels.sample(np.ascontiguousarray(image), u, v, idx, taps, chroma_limit, mode, tables, TABLE_STEPS, affine,
                       float(fc.exposure_scale), DECODE_LUT, ENCODE_LUT, out)
    else:
        out[idx] = sample_numpy(image, u, v, idx, taps, mode, tables, affine, fc.exposure_scale, chroma_limit)


def _scaled_at(coords: np.ndarray, idx: np.ndarray, scale: float) -> np.ndarray:
    """Pixel coordinates of the camera at `idx` in an image `scale` of its size (pixel centres kept on pixel
    centres); the other entries, which are not read, left 0."""
    out = np.zeros_like(coords)
    out[idx] = rescaled_pixels(coords[idx], np.float32(scale))
    return out


_NO_TABLES = np.zeros((3, 2), np.float32)
_NO_WEDGES = np.zeros((0, 6))


# ------------------------------------------------------------------------------ numpy references


def to_scan_order_numpy(order, rgb_r, best_camera, best_score, in_view, any_visible, rgb, camera_of, coloured,
                        occluded, score):
    """The reference of `kernels.to_scan_order`."""
    rgb[order], camera_of[order], score[order] = rgb_r, best_camera, np.maximum(best_score, 0.0)
    coloured[order], occluded[order] = best_camera >= 0, in_view & ~any_visible
    return (int((best_camera >= 0).sum()), int((~in_view).sum()), int((in_view & ~any_visible).sum()),
            int((any_visible & (best_camera < 0)).sum()))


def project_numpy(xyz, seg, transforms, intr, d, fisheye, r_max, width, height):
    """The reference of `kernels.project` (same maths, vectorised): (index, u, v, range, scale) of the
    points in the image."""
    t = transforms[seg]
    px, py, pz = (xyz[:, k].astype(np.float64) for k in range(3))
    x, y, z = (t[:, r, 0] * px + t[:, r, 1] * py + t[:, r, 2] * pz + t[:, r, 3] for r in range(3))
    front = z > kernels.Z_MIN
    zs = np.where(front, z, 1.0)
    a, b = x / zs, y / zs
    r2 = a * a + b * b
    if fisheye:
        r = np.sqrt(r2)
        th = np.arctan(r)
        t2 = th * th
        s = np.where(r > 1e-12, th * (1 + t2 * (d[0] + t2 * (d[1] + t2 * (d[4] + t2 * d[5])))) / np.maximum(r, 1e-12),
                     1.0)
        mag = (1 + t2 * (3 * d[0] + t2 * (5 * d[1] + t2 * (7 * d[4] + t2 * 9 * d[5])))) / (1 + r2)
        xd, yd = a * s, b * s
    else:
        radial = 1 + d[0] * r2 + d[1] * r2 * r2 + d[4] * r2 * r2 * r2
        mag = 1 + 3 * d[0] * r2 + 5 * d[1] * r2 * r2 + 7 * d[4] * r2 * r2 * r2
        if d[5] or d[6] or d[7]:
            den = 1 + d[5] * r2 + d[6] * r2 * r2 + d[7] * r2 * r2 * r2
            radial = radial / den
            mag = mag / den
        xd = a * radial + 2 * d[2] * a * b + d[3] * (r2 + 2 * a * a)
        yd = b * radial + d[2] * (r2 + 2 * b * b) + 2 * d[3] * a * b
    u = intr[0] * xd + intr[1] * yd + intr[2]
    v = intr[3] * yd + intr[4]
    ok = front & (r2 <= r_max * r_max) & (u >= -0.5) & (v >= -0.5) & (u < width - 0.5) & (v < height - 0.5)
    idx = np.flatnonzero(ok).astype(np.int32)
    rng = np.sqrt(x[idx] ** 2 + y[idx] ** 2 + z[idx] ** 2)
    return (idx, u[idx].astype(np.float32), v[idx].astype(np.float32), rng.astype(np.float32),
            np.clip(mag[idx], 0.05, 1.0).astype(np.float32))


def splat_min_range_numpy(idx, u, v, rng, scale, widen, cell, half_w, half_h, shape):
    """The reference of `kernels.splat_min_range` ((columns, rows) cells): one np.minimum.at per footprint
    offset."""
    gw, gh = shape
    buf = np.full(shape, np.inf, np.float32)
    hw = (np.float64(half_w) * scale * widen[idx]).astype(np.float64)
    hh = (np.float64(half_h) * scale).astype(np.float64)
    x0 = np.maximum(np.floor((u - hw) / cell).astype(int), 0)
    x1 = np.minimum(np.floor((u + hw) / cell).astype(int), gw - 1)
    y0 = np.maximum(np.floor((v - hh) / cell).astype(int), 0)
    y1 = np.minimum(np.floor((v + hh) / cell).astype(int), gh - 1)
    for dy in range(int((y1 - y0).max(initial=0)) + 1):
        for dx in range(int((x1 - x0).max(initial=0)) + 1):
            sel = (y0 + dy <= y1) & (x0 + dx <= x1)
            np.minimum.at(buf, (x0[sel] + dx, y0[sel] + dy), rng[sel])
    return buf


def compete_numpy(idx, u, v, vis, cx, cy, half_w, half_h, weight, camera, best_score, best_camera, best_u, best_v):
    """The reference of `kernels.compete` (updates the four arrays in place)."""
    if weight < 0:
        return
    du = (u.astype(np.float64) - cx) / half_w
    dv = (v.astype(np.float64) - cy) / half_h
    score = (np.maximum(1.0 - 0.5 * (du * du + dv * dv), 0.01) * weight).astype(np.float32)
    better = vis & (score > best_score[idx])
    at = idx[better]
    best_score[at], best_camera[at] = score[better], camera
    best_u[at], best_v[at] = u[better], v[better]


def visible_numpy(idx, u, v, rng, slack, cell, buf, abs_tol, rel_tol, in_view, any_visible):
    """The reference of `kernels.visible` (`buf` None: no occlusion test)."""
    vis = np.ones(len(idx), bool)
    if buf is not None:
        gy = np.floor(v.astype(np.float64) / cell).astype(int)
        gx = np.floor(u.astype(np.float64) / cell).astype(int)
        near = buf[np.clip(gx, 0, buf.shape[0] - 1), np.clip(gy, 0, buf.shape[1] - 1)].astype(np.float64)
        vis = rng <= near + abs_tol + rel_tol * rng.astype(np.float64) + slack[idx]
    in_view[idx] = True
    any_visible[idx[vis]] = True
    return vis


def sample_numpy(image, u, v, idx, taps, mode, tables, affine, exposure, chroma_limit=np.inf):
    """The reference of `kernels.sample`."""
    h, w = image.shape[:2]
    uu, vv = u[idx].astype(np.float64), v[idx].astype(np.float64)
    fu, fv = np.floor(uu), np.floor(vv)
    ax, ay = uu - fu, vv - fv
    iu, iv = fu.astype(int), fv.astype(int)
    wx = [1.0 - ax, np.ones_like(ax), np.ones_like(ax), ax]
    wy = [1.0 - ay, np.ones_like(ay), np.ones_like(ay), ay]
    total = np.zeros((len(idx), 3))
    for dy in range(4):
        y = np.clip(iv - 1 + dy, 0, h - 1)
        row = np.zeros((len(idx), 3))
        for dx in range(4):
            row += wx[dx][:, None] * image[y, np.clip(iu - 1 + dx, 0, w - 1), ::-1]
        total += wy[dy][:, None] * row
    mean = total / 9.0
    if taps:
        ru = np.floor(uu + 0.5).astype(int)
        rv = np.floor(vv + 0.5).astype(int)
        wide = np.zeros((len(idx), 3))
        for ty in taps:
            for tx in taps:
                wide += image[np.clip(rv + ty, 0, h - 1), np.clip(ru + tx, 0, w - 1), ::-1]
        wide /= len(taps) ** 2
        dl = (0.299 * mean[:, 0] + 0.587 * mean[:, 1] + 0.114 * mean[:, 2]) - (
            0.299 * wide[:, 0] + 0.587 * wide[:, 1] + 0.114 * wide[:, 2])
        mean = np.clip(mean + np.clip(wide + dl[:, None] - mean, -chroma_limit, chroma_limit), 0.0, 255.0)
    if mode == kernels.SAMPLE_PLAIN:
        return np.floor(mean + 0.5).astype(np.uint8)
    if mode == kernels.SAMPLE_TABLES:
        x = mean * TABLE_STEPS
        i = x.astype(int)
        ch = np.arange(3)
        return np.floor(tables[ch, i] + (x - i) * (tables[ch, i + 1] - tables[ch, i]) + 0.5).astype(np.uint8)
    return correct_means(mean, affine, exposure)
