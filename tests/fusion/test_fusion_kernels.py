"""Every numba kernel of the colouring stage against its numpy reference, on a real simulated rotation and
on random cameras (pinhole with 4, 5 or 8 coefficients, fisheye), so a change to either side is caught."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from calib.camera import project as camera_project
from calib.rig import CameraConfig
from calib.types import CameraFrame
from fusion import kernels
from fusion.colourise import (
    ColouriseOptions,
    _intrinsics,
    camera_view,
    camera_wedges,
    colourise,
    compete_numpy,
    depth_slack,
    depth_slack_numpy,
    project_numpy,
    splat_min_range_numpy,
    to_scan_order_numpy,
    visible_numpy,
)
from fusion.parallel import (
    MAX_WORKERS,
    PARALLEL_MIN_POINTS,
    available_cores,
    cgroup_cpu_quota,
    run_all,
    split_even,
    split_range,
    workers_for,
)
from fusion.surface import ring_geometry, ring_order, ring_order_numpy
from recorder.sim import default_rig
from replay.source import open_lidar


@pytest.fixture(scope="module")
def scan(light):
    source = open_lidar(light.mcap)
    model, _ = source.resolve_model(None)
    return next(s for s in source.scans(model) if s.index == 2)


def _camera(rng: np.random.Generator, model: str, n_d: int) -> CameraConfig:
    f = rng.uniform(400, 900)
    k = np.array([[f, rng.uniform(-1, 1), rng.uniform(600, 680)], [0, f * rng.uniform(0.98, 1.02),
                                                                   rng.uniform(330, 390)], [0, 0, 1]])
    d = rng.normal(0, 0.05, n_d)
    t = np.eye(4)
    yaw = rng.uniform(-np.pi, np.pi)
    fwd = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    t[:3, :3] = np.stack([right, np.cross(fwd, right), fwd])
    t[:3, 3] = rng.normal(0, 0.05, 3)
    return CameraConfig("c", "testpattern:c", 1280, 720, 30.0, model, k, d, t)


@pytest.mark.parametrize(("model", "n_d"), [("pinhole", 4), ("pinhole", 5), ("pinhole", 8), ("fisheye", 4)])
def test_projection_kernel_matches_numpy_and_opencv_model(scan, model, n_d):
    rng = np.random.default_rng(n_d + (model == "fisheye"))
    cam = _camera(rng, model, n_d)
    xyz = np.ascontiguousarray(scan.xyz)
    seg = np.zeros(len(xyz), np.int32)
    transforms = np.ascontiguousarray(cam.T_cam_lidar[None, :3, :])
    intr, d, fisheye, r_max = _intrinsics(cam)
    ref = project_numpy(xyz, seg, transforms, intr, d, fisheye, r_max, cam.width, cam.height)
    wedges = camera_wedges(cam, transforms)
    assert wedges is not None  # these lenses span < 170°: the kernel skips what lies outside their wedge
    for w in (np.zeros((0, 6)), wedges):
        out = [np.empty(len(xyz), np.int32)] + [np.empty(len(xyz), np.float32) for _ in range(4)]
        m = kernels.project(xyz, seg, transforms, intr, d, fisheye, r_max, cam.width, cam.height, w, *out)
        assert m > 1000
        np.testing.assert_array_equal(out[0][:m], ref[0])  # the wedge loses no point in the image
        for got, want in zip(out[1:], ref[1:]):
            np.testing.assert_allclose(got[:m], want, rtol=0, atol=2e-4)
    qx, qy = xyz[:, 0] - wedges[0, 0], xyz[:, 1] - wedges[0, 1]
    kept = (wedges[0, 2] * qy - wedges[0, 3] * qx >= 0) & (qx * wedges[0, 5] - qy * wedges[0, 4] >= 0)
    assert kept.mean() < 0.6  # and it does skip most of the scan
    # a moving rig: each point seen through its own segment's transform, each segment with its own wedge
    turns = [np.array([[np.cos(a), -np.sin(a), 0, 0.1 * a], [np.sin(a), np.cos(a), 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
             for a in np.radians([-4.0, 0.0, 5.0])]
    moving = np.ascontiguousarray(np.stack([(cam.T_cam_lidar @ m)[:3] for m in turns]))
    seg3 = np.random.default_rng(1).integers(0, 3, len(xyz)).astype(np.int32)
    got = [np.empty(len(xyz), np.int32)] + [np.empty(len(xyz), np.float32) for _ in range(4)]
    m3 = kernels.project(xyz, seg3, moving, intr, d, fisheye, r_max, cam.width, cam.height,
                         camera_wedges(cam, moving), *got)
    want = project_numpy(xyz, seg3, moving, intr, d, fisheye, r_max, cam.width, cam.height)
    np.testing.assert_array_equal(got[0][:m3], want[0])
    # and the pixels are calib.camera's projection (the model the simulator renders with)
    pc = xyz.astype(np.float64) @ cam.T_cam_lidar[:3, :3].T + cam.T_cam_lidar[:3, 3]
    uv = camera_project(pc[out[0][:m]], cam.K, cam.D, model)
    np.testing.assert_allclose(np.column_stack([out[1][:m], out[2][:m]]), uv, atol=2e-3)


def test_depth_buffer_visibility_and_competition_kernels(scan):
    cam = default_rig(3).rig.cameras[1]
    opts = ColouriseOptions()
    view = camera_view(scan, cam, opts)
    assert view.in_view.sum() > 5000 and view.visible.sum() < view.in_view.sum() + 1
    idx = np.flatnonzero(view.in_view).astype(np.int32)
    u, v, rng = view.u[idx], view.v[idx], view.rng[idx]
    shape = (640, 360)  # (columns, rows) of 2 px cells
    buf = np.full(shape, np.inf, np.float32)
    scale = np.random.default_rng(2).uniform(0.7, 1.0, len(idx)).astype(np.float32)
    widen = np.where(np.arange(len(scan)) % 7 == 0, 2.0, 1.0).astype(np.float32)
    kernels.splat_min_range(idx, u, v, rng, scale, widen, 2.0, 1.2, 5.0, buf)
    np.testing.assert_array_equal(buf, splat_min_range_numpy(idx, u, v, rng, scale, widen, 2.0, 1.2, 5.0, shape))
    slack = 2 * ring_geometry(scan.xyz, scan.ring, scan.azimuth).along
    masks = [np.zeros(len(scan), bool) for _ in range(4)]
    vis = np.empty(len(idx), np.bool_)
    kernels.visible(idx, u, v, rng, slack, 2.0, buf, 0.1, 0.03, vis, masks[0], masks[1])
    want = visible_numpy(idx, u, v, rng, slack, 2.0, buf, 0.1, 0.03, masks[2], masks[3])
    np.testing.assert_array_equal(vis, want)
    np.testing.assert_array_equal(masks[0], masks[2])
    np.testing.assert_array_equal(masks[1], masks[3])
    assert 0 < (~vis).sum() < 0.5 * len(vis)  # some hidden, most seen
    everything = np.empty(len(idx), np.bool_)  # no buffer: no occlusion test
    kernels.visible(idx, u, v, rng, slack, 2.0, np.zeros((0, 0), np.float32), 0.1, 0.03, everything, *masks[:2])
    assert everything.all() and masks[1][idx].all()
    n = len(scan)
    a = [np.full(n, -1.0, np.float32), np.full(n, -1, np.int8), np.zeros(n, np.float32), np.zeros(n, np.float32)]
    b = [x.copy() for x in a]
    for k, (cx, weight) in enumerate(((340.0, 0.8), (940.0, 0.8), (640.0, -1.0))):
        args = (idx, u, v, vis, cx, 360.0, 640.0, 360.0, weight, k)
        kernels.compete(*args, *a)
        compete_numpy(*args, *b)
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_allclose(a[0], b[0], atol=1e-6)
    np.testing.assert_array_equal(a[2], b[2])
    np.testing.assert_array_equal(a[3], b[3])
    won = a[1] >= 0
    np.testing.assert_array_equal(a[2][won], view.u[won])  # the winner's pixel is kept with it
    assert set(np.unique(a[1])) == {-1, 0, 1}  # the camera without a frame never wins


@pytest.mark.parametrize("taps, limit", [((), np.inf), ((-5, 0, 5), np.inf), ((-5, 0, 5), 3.0)])
@pytest.mark.parametrize("mode", ["plain", "per channel", "3x3"])
def test_sampling_kernel(taps, limit, mode):
    from fusion.colour import FrameColour
    from fusion.colourise import _sample

    rng = np.random.default_rng(7)
    image = rng.integers(0, 256, (90, 120, 3), dtype=np.uint8)
    u = rng.uniform(-0.49, 119.49, 3000).astype(np.float32)
    v = rng.uniform(-0.49, 89.49, 3000).astype(np.float32)
    idx = np.sort(rng.choice(3000, 2000, replace=False)).astype(np.int64)
    matrix = {"plain": np.eye(3), "per channel": np.diag([1.05, 0.95, 1.1]),
              "3x3": np.array([[1.05, 0.02, -0.01], [0.0, 0.95, 0.03], [0.01, 0.0, 1.1]])}[mode]
    offsets = [[0.0]] * 3 if mode == "plain" else [[0.01], [-0.02], [0.0]]
    fc = FrameColour(np.hstack([matrix, offsets]), 1.0 if mode == "plain" else 1.7)
    assert fc.plain == (mode == "plain") and fc.per_channel == (mode != "3x3")
    t = taps or None
    out, ref = np.zeros((3000, 3), np.uint8), np.zeros((3000, 3), np.uint8)
    frame = CameraFrame("cam", 0.0, image)
    _sample(frame, u, v, idx, t, limit, fc, "numba", out)
    _sample(frame, u, v, idx, t, limit, fc, "numpy", ref)
    assert not out[np.setdiff1d(np.arange(3000), idx)].any()  # only the rows asked for are written
    out, ref = out[idx], ref[idx]
    assert (np.abs(out.astype(int) - ref.astype(int)) > 1).sum() == 0  # float order may move a rounding
    assert (out != ref).any(1).mean() < 0.002
    if mode == "per channel":  # the tables are the 3×3 path's chain evaluated exactly, not through its
        # 4096-entry lookup tables (≈ 0.1 level apart here): at most a level apart, rarely
        from fusion.colour import DECODE_LUT, ENCODE_LUT

        full = np.zeros((3000, 3), np.uint8)
        kernels.sample(image, u, v, idx, t, limit, kernels.SAMPLE_AFFINE, fc.tables, 2, fc.affine, fc.exposure_scale,
                       DECODE_LUT, ENCODE_LUT, full)
        full = full[idx]
        assert np.abs(out.astype(int) - full.astype(int)).max() <= 1 and (out != full).any(1).mean() < 0.10
    if taps and limit < np.inf and mode == "plain":  # the taps move no channel further than the limit (and
        # the two roundings) from the box's own colour; on random pixels they would move most by far more
        box = np.zeros((3000, 3), np.uint8)
        _sample(frame, u, v, idx, None, np.inf, fc, "numba", box)
        moved = np.abs(out.astype(int) - box[idx].astype(int))
        assert moved.max() <= 4 and (moved >= 3).mean() > 0.5
    if mode == "plain" and not taps:  # the 3×3 box at an integer position is the plain mean of the 9 pixels
        iu, iv = int(u[idx[5]]), int(v[idx[5]])
        one = np.zeros((1, 3), np.uint8)
        _sample(frame, np.array([iu], np.float32), np.array([iv], np.float32), np.zeros(1, np.int64), t, limit, fc,
                "numba", one)
        ys, xs = slice(max(iv - 1, 0), iv + 2), slice(max(iu - 1, 0), iu + 2)
        if 1 <= iu < 119 and 1 <= iv < 89:
            np.testing.assert_array_equal(one[0], np.floor(image[ys, xs, ::-1].reshape(-1, 3).mean(0) + 0.5))


@pytest.mark.parametrize("snap", [True, False])
def test_ring_pass_kernel(scan, snap):
    a = ring_geometry(scan.xyz, scan.ring, scan.azimuth, snap=snap)
    b = ring_geometry(scan.xyz, scan.ring, scan.azimuth, snap=snap, backend="numpy")
    np.testing.assert_allclose(a.snapped, b.snapped, atol=1e-5)
    np.testing.assert_allclose(a.along, b.along, atol=1e-5)
    np.testing.assert_allclose(a.across, b.across, atol=1e-5)
    assert (a.edge != b.edge).sum() <= 2  # a float rounding may tip a point right at the threshold
    moved = np.linalg.norm(a.snapped - scan.xyz, axis=1)
    if snap:  # noise-sized moves, nearly all points
        assert 0.8 < (moved > 0).mean() and np.median(moved[moved > 0]) < 0.03
    else:
        assert moved.max() == 0
    assert 0.001 < a.edge.mean() < 0.2 and np.median(a.along) < 0.05 and np.percentile(a.across, 95) > 0.05


def test_a_frame_at_half_size_is_read_where_the_points_land_in_it():
    """A frame decoded at half its camera's size (`CameraFrame.scale`) is sampled at the camera's pixels scaled
    to it: on an image of flat 32 px blocks and the same image at half size (flat 16 px blocks), points well
    inside a block take its colour from both, with the box alone and with the chroma grid (5 px of the camera,
    3 of the half-size frame)."""
    import cv2

    from fusion.colour import FrameColour
    from fusion.colourise import _sample

    rng = np.random.default_rng(3)
    blocks = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)
    full = np.repeat(np.repeat(blocks, 32, axis=0), 32, axis=1)  # 384 × 512
    half = cv2.resize(full, (256, 192), interpolation=cv2.INTER_AREA)
    by, bx = rng.integers(0, 12, 500), rng.integers(0, 16, 500)
    u = (bx * 32 + rng.uniform(12.0, 20.0, 500)).astype(np.float32)  # the grid's boxes inside the block
    v = (by * 32 + rng.uniform(12.0, 20.0, 500)).astype(np.float32)
    idx = np.arange(500)
    for taps in (None, (-5, 0, 5)):
        a, b = np.zeros((500, 3), np.uint8), np.zeros((500, 3), np.uint8)
        _sample(CameraFrame("cam", 0.0, full), u, v, idx, taps, np.inf, FrameColour(), "numba", a)
        _sample(CameraFrame("cam", 0.0, half, scale=0.5), u, v, idx, taps, np.inf, FrameColour(), "numba", b)
        assert np.array_equal(a, b) and np.array_equal(a, blocks[by, bx][:, ::-1])  # (BGR in, RGB out)


def test_ring_order_and_slack_kernels(scan):
    for ring in (scan.ring, scan.ring.astype(np.int64), np.random.default_rng(4).integers(0, 64, 5000).astype(np.uint8),
                 np.zeros(0, np.uint8)):
        (a, sa), (b, sb) = ring_order(ring), ring_order_numpy(ring)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(sa, sb)
    geometry = ring_geometry(scan.xyz, scan.ring, scan.azimuth)
    (slack, widen), (slack_ref, widen_ref) = depth_slack(geometry, 2.0), depth_slack_numpy(geometry, 2.0)
    np.testing.assert_array_equal(slack, slack_ref)
    assert (widen != widen_ref).sum() <= 1 and (widen_ref == 2.0).sum() > 10  # a range right at 3 m may tip


def test_scan_order_kernel():
    rng = np.random.default_rng(5)
    n = 3000
    order = rng.permutation(n)
    rgb_r = rng.integers(0, 256, (n, 3)).astype(np.uint8)
    best_camera = rng.integers(-1, 4, n).astype(np.int8)
    best_score = np.where(best_camera >= 0, rng.random(n), -1.0).astype(np.float32)
    in_view, any_visible = rng.random(n) < 0.9, rng.random(n) < 0.8
    outs = []
    for fn in (kernels.to_scan_order, to_scan_order_numpy):
        arrays = (np.empty_like(rgb_r), np.empty_like(best_camera), np.empty(n, bool), np.empty(n, bool),
                  np.empty_like(best_score))
        counts = fn(order, rgb_r, best_camera, best_score, in_view, any_visible, *arrays)
        outs.append((tuple(int(c) for c in counts), arrays))
    assert outs[0][0] == outs[1][0] and outs[0][0][0] == (best_camera >= 0).sum()
    for x, y in zip(outs[0][1], outs[1][1]):
        np.testing.assert_array_equal(x, y)


@pytest.fixture(scope="module")
def frames(light):
    import cv2

    from recorder.recording import RecordingReader

    out = {}
    with RecordingReader(light.mcap) as r:
        for im in r.images():
            out.setdefault(im.camera, CameraFrame(im.camera, im.stamp_ns * 1e-9, cv2.imdecode(
                np.frombuffer(im.data, np.uint8), cv2.IMREAD_COLOR)))
    return out


def test_whole_stage_numba_equals_numpy(scan, frames):
    rig = default_rig(3).rig
    a, sa = colourise(scan, rig.cameras, frames)
    b, sb = colourise(scan, rig.cameras, frames, backend="numpy")
    assert sa == sb
    np.testing.assert_array_equal(a.camera, b.camera)
    assert (np.abs(a.rgb.astype(int) - b.rgb.astype(int)) > 1).sum() == 0


def test_ring_order_gather_kernel(scan):
    order, _starts = ring_order(scan.ring)
    for xyz in (np.ascontiguousarray(scan.xyz), np.asfortranarray(scan.xyz)):  # a decoder may store by columns
        out = (np.empty((len(order), 3), np.float32), np.empty_like(scan.azimuth), np.empty_like(scan.time),
               np.empty_like(scan.ring))
        kernels.to_ring_order(order, xyz, scan.azimuth, scan.time, scan.ring, *out)
        for got, want in zip(out, (xyz[order], scan.azimuth[order], scan.time[order], scan.ring[order])):
            np.testing.assert_array_equal(got, want)


def test_shares_of_the_work():
    assert split_range(10, 3) == [(0, 3), (3, 6), (6, 10)] and split_range(0, 2) == [(0, 0)]
    assert split_range(5, 1) == [(0, 5)]
    weights = [100, 1, 1, 100, 50, 50]
    parts = split_even(weights, 2)
    assert parts[0][0] == 0 and parts[-1][1] == len(weights) and all(a[1] == b[0] for a, b in zip(parts, parts[1:]))
    sums = [sum(weights[a:b]) for a, b in parts]
    assert len(parts) == 2 and max(sums) - min(sums) <= 100
    assert workers_for(30_000) == 1 and workers_for(30_000, 2) == 2 and workers_for(10**6, 0) == 1
    assert workers_for(PARALLEL_MIN_POINTS) == min(MAX_WORKERS, available_cores())
    assert run_all(lambda x: x * x, range(7), 3) == [x * x for x in range(7)]


def test_a_control_groups_cpu_quota_caps_the_cores(tmp_path):
    """A container limited to 1.5 CPUs uses 2 threads however many cores its mask shows; a limit on a group
    above the process's counts; no limit, all the mask's cores."""
    mask = len(os.sched_getaffinity(0))

    def tree(name: str, groups: str, files: dict[str, str]) -> tuple[Path, Path]:
        root = tmp_path / name
        for rel, text in files.items():
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            (root / rel).write_text(text)
        root.mkdir(exist_ok=True)
        (tmp_path / f"{name}.cgroup").write_text(groups)
        return root, tmp_path / f"{name}.cgroup"

    v2 = tree("v2", "0::/\n", {"cpu.max": "150000 100000\n"})
    v1 = tree("v1", "4:cpu,cpuacct:/\n3:memory:/x\n", {"cpu/cpu.cfs_quota_us": "50000\n",
                                                       "cpu/cpu.cfs_period_us": "100000\n"})
    parent = tree("parent", "0::/a/b\n", {"a/b/cpu.max": "max 100000\n", "a/cpu.max": "300000 100000\n"})
    free = tree("free", "0::/\n", {"cpu.max": "max 100000\n"})
    bare = tree("bare", "", {})
    assert cgroup_cpu_quota(*v2) == 1.5 and available_cores(*v2) == min(mask, 2)
    assert cgroup_cpu_quota(*v1) == 0.5 and available_cores(*v1) == 1
    assert cgroup_cpu_quota(*parent) == 3.0 and available_cores(*parent) == min(mask, 3)
    assert cgroup_cpu_quota(*free) is None and available_cores(*free) == mask
    assert cgroup_cpu_quota(*bare) is None and available_cores(*bare) == mask


def test_threads_give_the_same_colours_and_counts(scan, frames):
    """Shared out over threads (rings, cameras, points), the result is the one thread's, bit for bit: on a
    still rig, and on a moving one (a pose function, per-segment transforms)."""
    rig = default_rig(3).rig
    a = ring_geometry(scan.xyz, scan.ring, scan.azimuth, workers=1)
    b = ring_geometry(scan.xyz, scan.ring, scan.azimuth, workers=3)
    for f in ("snapped", "along", "across", "edge"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))

    def poses(t):
        out = np.tile(np.eye(4), (len(t), 1, 1))
        out[:, 0, 3] = 1.2 * (t - scan.time.min())  # walking pace along x, turning slowly
        c, s_ = np.cos(0.3 * t), np.sin(0.3 * t)
        out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = c, -s_, s_, c
        return out

    for pose_fn in (None, poses):
        one, s1 = colourise(scan, rig.cameras, frames, poses=pose_fn, workers=1)
        two, s2 = colourise(scan, rig.cameras, frames, poses=pose_fn, workers=2)
        assert s1 == s2 and s1.coloured > 0.5 * s1.points
        for f in ("rgb", "coloured", "camera", "occluded", "score"):
            np.testing.assert_array_equal(getattr(one, f), getattr(two, f))


def test_a_nan_pose_projects_nothing_and_colours_nothing(scan):
    """A NaN in a pose (a broken trajectory) makes every coordinate NaN: the projection must refuse those
    points (they pass every `<` test), or the depth buffer's unsigned indices would write outside it."""
    cam = default_rig(3).rig.camera("cam_front")
    bad = np.ascontiguousarray(cam.T_cam_lidar[None, :3, :].copy())
    bad[0, 0, 3] = np.nan
    intr, d, fisheye, r_max = _intrinsics(cam)
    out = [np.empty(len(scan), np.int32)] + [np.empty(len(scan), np.float32) for _ in range(4)]
    m = kernels.project(np.ascontiguousarray(scan.xyz), np.zeros(len(scan), np.int32), bad, intr, d, fisheye, r_max,
                        cam.width, cam.height, np.zeros((0, 6)), *out)
    assert m == 0
    frame = CameraFrame("cam_front", scan.stamp, np.full((cam.height, cam.width, 3), 90, np.uint8))
    coloured, stats = colourise(scan, [cam], {"cam_front": frame},
                                poses=lambda t: np.full((len(np.atleast_1d(t)), 4, 4), np.nan))
    assert stats.coloured == 0 and not coloured.coloured.any()


def test_a_nan_exposure_scale_samples_black_not_garbage():
    """The 3×3 path looks its result up in a table by the linear value: a NaN scale must not index it."""
    from fusion.colour import DECODE_LUT, ENCODE_LUT, FrameColour

    image = np.full((20, 20, 3), 120, np.uint8)
    fc = FrameColour(np.array([[1.0, 0.1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]), float("nan"))
    out = np.full((5, 3), 7, np.uint8)
    u = v = np.full(5, 10.0, np.float32)
    kernels.sample(image, u, v, np.arange(5), None, np.inf, kernels.SAMPLE_AFFINE, fc.tables, 2, fc.affine,
                   fc.exposure_scale, DECODE_LUT, ENCODE_LUT, out)
    assert (out == 0).all()
