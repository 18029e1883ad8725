"""The cameras' motion constraint on synthetic views with a known answer: depth from the LiDAR's rings,
and one twist from several cameras' tracks."""

from __future__ import annotations

import numpy as np
import pytest

from mapping.lie import se3_exp
from mapping.visual import (
    REPEAT_GREY_LEVELS,
    Tracks,
    VisualConfig,
    VisualOdometry,
    plane_depths,
    plane_depths_reference,
    repeated,
    solve_twist,
)
from recorder.sim import default_rig

RING_STEP_DEG = 1.33  # the Puck Hi-Res's spacing
CFG = VisualConfig()


def _rings_on_wall(distance: float, noise_m: float, rng: np.random.Generator, rings: int = 16) -> np.ndarray:
    """A wall `distance` m ahead (camera frame, z forward) swept by rings every 1.33° and 0.2°, with range
    noise: the points a camera-mounted Puck would give."""
    elev = np.radians((np.arange(rings) - rings / 2 + 0.5) * RING_STEP_DEG)
    az = np.radians(np.arange(-40.0, 40.0, 0.2))
    e, a = np.meshgrid(elev, az, indexing="ij")
    rays = np.stack([np.tan(a.ravel()), np.tan(e.ravel()) / np.cos(a.ravel()), np.ones(e.size)], 1)
    pts = rays * distance
    r = np.linalg.norm(pts, axis=1, keepdims=True)
    return pts * (1 + rng.normal(0, noise_m, (len(pts), 1)) / r)


def test_depth_between_rings_is_the_wall_s():
    rng = np.random.default_rng(0)
    pts = _rings_on_wall(1.2, 0.015, rng)
    rays = rng.uniform([-0.6, -0.1], [0.6, 0.1], (300, 2))
    z = plane_depths(rays, pts, CFG, focal=576.0)
    ok = np.isfinite(z)
    assert ok.mean() > 0.9
    assert np.median(np.abs(z[ok] - 1.2)) < 0.004  # 1.5 cm range noise averaged over the plane
    assert np.abs(z[ok] - 1.2).max() < 0.02


def test_no_depth_from_one_ring_or_across_an_edge():
    rng = np.random.default_rng(1)
    one_ring = _rings_on_wall(1.2, 0.0, rng, rings=1)
    assert np.isnan(plane_depths(np.array([[0.0, 0.03]]), one_ring, CFG, 576.0)).all()  # a line, not a plane
    near, far = _rings_on_wall(1.2, 0.0, rng), _rings_on_wall(3.0, 0.0, rng)
    edge = np.vstack([near[near[:, 0] < 0], far[far[:, 0] >= 0]])  # a pillar's edge before a far wall
    z = plane_depths(np.array([[0.0, 0.0], [-0.3, 0.0], [0.4, 0.0]]), edge, CFG, 576.0)
    assert np.isnan(z[0]) and abs(z[1] - 1.2) < 0.01 and abs(z[2] - 3.0) < 0.02


def test_plane_depths_match_their_numpy_reference():
    """The numba fit against the numpy one on walls, a pillar's edge, one ring and sparse neighbourhoods: the
    same rays get a depth, the same depth."""
    rng = np.random.default_rng(2)
    near, far = _rings_on_wall(1.2, 0.015, rng), _rings_on_wall(3.0, 0.015, rng)
    scenes = [_rings_on_wall(1.2, 0.015, rng), np.vstack([near[near[:, 0] < 0], far[far[:, 0] >= 0]]),
              _rings_on_wall(2.0, 0.0, rng, rings=1), _rings_on_wall(1.5, 0.02, rng)[::7]]
    for pts in scenes:
        rays = rng.uniform([-0.7, -0.15], [0.7, 0.15], (400, 2))
        z, ref = plane_depths(rays, pts, CFG, 576.0), plane_depths_reference(rays, pts, CFG, 576.0)
        assert np.array_equal(np.isnan(z), np.isnan(ref))
        assert np.allclose(z[~np.isnan(z)], ref[~np.isnan(ref)], rtol=0, atol=1e-9)


def _tracks(twist: np.ndarray, rng: np.random.Generator, noise_px: float, outliers: float) -> list[Tracks]:
    cams = [c for c in default_rig(1).rig.cameras]
    out = []
    for k, cam in enumerate(cams):
        dt = 0.1 + 0.003 * k  # every camera's frames their own interval apart
        z = rng.uniform(1.0, 8.0, 200)
        pts = np.column_stack([rng.uniform(-0.8, 0.8, 200) * z, rng.uniform(-0.3, 0.3, 200) * z, z])
        motion = cam.T_cam_lidar @ se3_exp(-twist * dt) @ np.linalg.inv(cam.T_cam_lidar)
        moved = pts @ motion[:3, :3].T + motion[:3, 3]
        seen = moved[:, :2] / moved[:, 2:3] + rng.normal(0, noise_px / cam.K[0, 0], (200, 2))
        bad = rng.random(200) < outliers
        seen[bad] += rng.uniform(-0.05, 0.05, (int(bad.sum()), 2))  # a moving person, a mismatch
        out.append(Tracks(cam, 10.0 + k * 0.01, dt, pts, seen))
    return out


@pytest.mark.parametrize("outliers", [0.0, 0.2])
def test_one_twist_from_four_cameras(outliers: float):
    rng = np.random.default_rng(2)
    truth = np.array([0.9, 0.02, -0.01, np.radians(0.5), np.radians(-1.0), np.radians(8.0)])  # walking, turning
    motion = solve_twist(_tracks(truth, rng, 0.3, outliers), np.zeros(6))
    assert motion is not None and motion.cameras == 4
    assert np.abs(motion.twist[:3] - truth[:3]).max() < 0.004  # m/s: under half a mm per rotation
    assert np.degrees(np.abs(motion.twist[3:] - truth[3:]).max()) < 0.05  # °/s: 0.005° a rotation
    assert motion.rms_px < 0.6
    sigma = motion.translation_sigma(np.array([1.0, 0.0, 0.0]), 0.1)
    assert 1e-5 < sigma < 1e-3  # the solver knows it is sure to a fraction of a millimetre


def test_the_solvers_residuals_match_their_numpy_reference():
    """The numba residuals the solver takes against the numpy reference, for the solver's seven twists at a
    time (from none to a fast turn), cameras with different numbers of tracks and points close to the
    camera's plane (held at 1 mm)."""
    from mapping.visual import _residuals_at, _TrackSet

    rng = np.random.default_rng(5)
    tracks = _tracks(np.array([0.9, 0.0, 0.0, 0.0, 0.0, np.radians(30.0)]), rng, 0.3, 0.2)
    tracks[1] = Tracks(tracks[1].camera, tracks[1].start, tracks[1].dt, tracks[1].points[:17], tracks[1].seen[:17])
    tracks[2].points[:5, 2] = rng.uniform(-0.01, 0.002, 5)
    lidar_T_cam = [np.linalg.inv(t.camera.T_cam_lidar) for t in tracks]
    twists = np.vstack([np.zeros(6), rng.normal(0, 1.0, (5, 6)), [0, 0, 0, 0, 0, 1e-7]])
    got, ref = _TrackSet.of(tracks).residuals(twists), _residuals_at(twists, tracks, lidar_T_cam)
    assert got.shape == ref.shape == (7, 2 * sum(len(t.points) for t in tracks))
    assert np.allclose(got, ref, rtol=1e-12, atol=1e-9)


def test_a_resent_picture_is_told_from_a_new_capture_of_a_still_scene():
    """A camera's picture sent again differs by nothing (or by JPEG's rounding), a new capture of the same still
    scene by its sensor noise; the test is the mean absolute difference, as numpy computes it."""
    rng = np.random.default_rng(4)
    scene = rng.integers(20, 230, (360, 640)).astype(np.float64)

    def capture(sigma: float) -> np.ndarray:
        return np.clip(np.rint(scene + rng.normal(0, sigma, scene.shape)), 0, 255).astype(np.uint8)

    first = capture(1.5)
    nudged = first.copy()
    nudged[::7, ::3] += 1  # a re-encoded copy: one level here and there
    for other, resent in ((first, True), (nudged, True), (capture(1.5), False), (capture(0.5), False)):
        mean = float(np.abs(first.astype(np.int16) - other).mean())
        assert repeated(first, other) == (mean < REPEAT_GREY_LEVELS) == resent
    assert not repeated(first, first[:, :320])  # another size is another picture


def test_tracks_that_do_not_agree_give_no_motion():
    """With 40 % of the tracks wild (dark, noisy frames) the motion of the rest is not trusted."""
    rng = np.random.default_rng(2)
    truth = np.array([0.9, 0.02, -0.01, 0.0, 0.0, 0.0])
    assert solve_twist(_tracks(truth, rng, 0.3, 0.4), np.zeros(6)) is None


def test_cameras_looking_along_the_travel_sit_out():
    cameras = {c.name: c for c in default_rig(1).rig.cameras}
    vo = VisualOdometry(cameras)
    assert vo.choose(np.array([0.6, 0.0, 0.0, 0, 0, 0])) == ("cam_left", "cam_right")  # forward: the side ones
    assert vo.choose(np.array([0.0, -0.6, 0.0, 0, 0, 0])) == ("cam_front", "cam_back")  # sideways
    assert vo.choose(np.array([0.05, 0.0, 0.0, 0, 0, 0])) == tuple(cameras)  # at rest or creeping: all


def test_too_few_tracks_give_no_motion():
    rng = np.random.default_rng(3)
    tracks = _tracks(np.zeros(6), rng, 0.3, 0.0)
    few = [Tracks(t.camera, t.start, t.dt, t.points[:8], t.seen[:8]) for t in tracks]  # 32 < 40
    assert solve_twist(few, np.zeros(6)) is None


def test_tracks_found_ahead_give_the_same_motion(field_walk):
    """`prepare` (the tracks found while the scan registers, for the cameras the motion so far picks) then
    `motion` against `motion` alone: the same twist to the bit, whether the guess picked the cameras the
    LiDAR's estimate picks or others (then `motion` tracks those itself)."""
    import copy

    from replay.streams import RecordingStreams

    streams = RecordingStreams(field_walk.mcap)
    rotations = []
    for rotation in streams.rotations():
        rotations.append(rotation)
        if len(rotations) == 8:
            break
    cameras = {c.name: c for c in streams.rig.cameras if c.calibrated}
    first, second = rotations[-2], rotations[-1]
    vo = VisualOdometry(cameras)
    vo.remember(first.motion_frames, lambda t: np.eye(4), first.scan.xyz.astype(np.float64))
    frames = second.motion_frames
    forward, sideways = np.array([0.6, 0, 0, 0, 0, 0.0]), np.array([0, -0.6, 0, 0, 0, 0.0])
    alone = copy.deepcopy(vo)
    motion, found = alone.motion(frames, forward)
    assert motion is not None and found >= CFG.min_tracks  # tracks were found: the comparison says something
    for guess in (forward, sideways):
        ahead = copy.deepcopy(vo)
        ahead.prepare(frames, guess)
        again, found_again = ahead.motion(frames, forward)
        assert found_again == found and np.array_equal(again.twist, motion.twist)
        assert ahead.chosen == alone.chosen
