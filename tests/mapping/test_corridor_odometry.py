"""The corridor odometry end to end: KISS-ICP with the cameras' motion where the scan is degenerate, against
the simulator's true trajectory and against KISS-ICP alone with the same settings, and the degeneracy
measure on simulated and real scans.

The rig is the simulator's true one (a calibrated rig: `litmap calib extrinsic` reaches ≤ 5 mm / 0.03° on
the field profile); the full-length figures (field profile, DARK, the crossing with four cameras) are
`litmap bench odometry`'s.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mapping.evaluation import _truth_at
from mapping.odometry import OdometryConfig, cameras_wanted
from recorder.sim import default_rig
from recorder.sim.record import true_trajectory
from replay.bench_odometry import odometry_over


def _true_rig(*names: str):
    rig = default_rig(1).rig
    return replace(rig, cameras=tuple(c for c in rig.cameras if c.name in names))


def _truth(mcap: Path, times) -> np.ndarray:
    return _truth_at(np.asarray(times), *true_trajectory(mcap))


@pytest.fixture(scope="module")
def corridor_runs(corridor_walk):
    rig = _true_rig("cam_left", "cam_right")
    return odometry_over(corridor_walk.mcap, rig, True), odometry_over(corridor_walk.mcap, rig, False)


def test_cameras_hold_the_corridor_where_kiss_icp_drifts(corridor_walk, corridor_runs):
    ours, kiss = corridor_runs
    e_ours, e_kiss = ours.error(corridor_walk.mcap), kiss.error(corridor_walk.mcap)
    print(f"\nLiDAR + cameras: {e_ours.line()}, {ours.ms_per_scan:.0f} ms per scan\n"
          f"KISS-ICP alone:  {e_kiss.line()}, {kiss.ms_per_scan:.0f} ms per scan")
    assert e_kiss.distance_m > 4.5
    assert e_ours.ate_m <= 0.05 and e_ours.drift_pct <= 1.0
    assert e_kiss.drift_pct >= 3.0  # measured 7.4 % over these 6 s (4.1 % over 10 s), all along the corridor
    assert e_kiss.axis_rms_m[0] > 10 * e_ours.axis_rms_m[0]
    assert e_ours.axis_rms_m[1] < 0.01  # across the corridor the LiDAR's own answer stays
    assert ours.share("lidar+cameras") > 0.9


def test_starts_from_rest_without_going_backwards(corridor_walk, corridor_runs):
    """The constant-velocity model knows nothing at the start; the cameras see the rig pull away."""
    ours, _ = corridor_runs
    poses = np.stack(ours.poses[:20])  # the first 2 s: the 1.5 s ramp from rest
    truth = _truth(corridor_walk.mcap, ours.times[:20])
    along = (np.linalg.inv(poses[0]) @ poses)[:, 0, 3]
    true_along = (np.linalg.inv(truth[0]) @ truth)[:, 0, 3]
    assert np.diff(along).min() > -0.002
    assert np.abs(along - true_along).max() < 0.01


def test_degeneracy_flags_the_corridor_axis_not_the_crossing(walk_to_crossing_lidar):
    run = odometry_over(walk_to_crossing_lidar.mcap, default_rig(1).rig, cameras=False)
    truth = _truth(walk_to_crossing_lidar.mcap, run.times)
    xy = truth[:, :2, 3]
    straight = np.flatnonzero(xy[:, 0] < -3.0)  # the west corridor, 1.8 m or more before the crossing
    crossing = np.flatnonzero((np.abs(xy[:, 0]) < 1.2) & (np.abs(xy[:, 1]) < 1.2))
    assert len(straight) > 80 and len(crossing) > 10

    def flags_axis(k: int) -> bool:
        axis = truth[k, :3, :3].T @ np.array([1.0, 0.0, 0.0])  # the corridor's axis in the LiDAR's frame
        weak = run.constraints[k].degenerate
        return bool(weak.shape[1] and np.abs(axis @ weak).max() > 0.9)

    def horizontal_flagged(k: int) -> bool:
        weak = run.constraints[k].degenerate
        return bool(weak.shape[1] and (np.abs(weak[2]) < 0.8).any())

    assert np.mean([flags_axis(k) for k in straight]) > 0.95
    assert not any(horizontal_flagged(k) for k in crossing)
    # the vertical: a ±10° Puck 1.05 m up sees the floor only beyond 6 m, the scan alone does not hold it
    assert np.mean([(np.abs(run.constraints[k].degenerate[2]) > 0.9).any() for k in crossing]) > 0.9


def test_dark_frames_still_carry_the_motion(dark_walk):
    """0.5 lx on the ideal profile: 30 ms exposures blur the frames once the rig moves, too much for colouring
    but not for tracking corners (the odometry takes the nearest frame, blurred or not)."""
    rig = _true_rig("cam_front", "cam_left")
    ours, kiss = odometry_over(dark_walk.mcap, rig, True), odometry_over(dark_walk.mcap, rig, False)
    e_ours, e_kiss = ours.error(dark_walk.mcap), kiss.error(dark_walk.mcap)
    print(f"\n0.5 lx ideal, LiDAR + cameras: {e_ours.line()} (cameras in {100 * ours.share('lidar+cameras'):.0f} % "
          f"of rotations)\n0.5 lx ideal, KISS-ICP alone: {e_kiss.line()}")
    assert ours.share("lidar+cameras") > 0.8
    assert e_ours.final_m < 0.02 < 0.1 < e_kiss.final_m  # from rest: the constant-velocity model lags the start


def test_dark_webcams_fall_back_to_the_lidar_and_say_why(field_dark_walk):
    """0.5 lx on the field profile: the webcams' frames give too few tracks, so every pose is the LiDAR's, and
    each rotation says why; the trajectory is KISS-ICP's own."""
    rig = default_rig(1, profile="field").rig
    rig = replace(rig, cameras=tuple(c for c in rig.cameras if c.name in ("cam_left", "cam_right")))
    ours, kiss = odometry_over(field_dark_walk.mcap, rig, True), odometry_over(field_dark_walk.mcap, rig, False)
    e_ours, e_kiss = ours.error(field_dark_walk.mcap), kiss.error(field_dark_walk.mcap)
    print(f"\n0.5 lx field, LiDAR + cameras: {e_ours.line()}\n0.5 lx field, KISS-ICP alone: {e_kiss.line()}")
    fallbacks = [r for s, r in zip(ours.sources, ours.reasons) if s == "lidar"]
    assert len(fallbacks) >= 0.9 * len(ours.sources)
    tried = [r for r in fallbacks if "tracks, too few" in r]
    resting = [r for r in fallbacks if r.startswith("cameras resting")]
    assert all(fallbacks) and len(tried) + len(resting) >= len(fallbacks) - 1
    # after five rotations without their help the cameras rest; they are tried again after 5 rotations, then
    # after twice as many each time they fail (up to 40)
    tries = [i for i, (s, r) in enumerate(zip(ours.sources, ours.reasons)) if s == "lidar" and "tracks, too few" in r]
    gaps = np.diff(tries)
    first = int(np.argmax(gaps > 1))
    assert np.all(gaps[:first] == 1) and first >= 4, tries
    c = OdometryConfig()
    expected = [min(c.camera_retry_every * 2 ** k, c.camera_retry_max) for k in range(len(gaps) - first)]
    assert list(gaps[first:]) == expected and len(expected) >= 1, tries
    assert len(resting) >= 0.5 * len(fallbacks)
    assert e_ours.final_m <= e_kiss.final_m + 0.005


def test_resting_cameras_are_tried_less_often_each_time_they_fail():
    c = OdometryConfig()
    plan = [cameras_wanted(u, c) for u in range(400)]
    tries = [u for u, w in enumerate(plan) if w == "track"]
    assert tries[:5] == [0, 1, 2, 3, 4] and list(np.diff(tries[4:10])) == [5, 10, 20, 40, 40]
    assert all(plan[u - 1] == "remember" for u in tries[5:])  # the rotation before each try finds corners
    assert plan.count("remember") == len(tries) - 5 and plan.count("rest") == 400 - 2 * len(tries) + 5


def test_degeneracy_on_a_real_vlp16_names_the_direction_kiss_icp_wanders_along(shared_data):
    """A real VLP-16 standing still (VeloView's test capture): KISS-ICP's positions scatter along the one
    horizontal direction the measure flags, and hardly across it."""
    run = odometry_over(shared_data / "velodyne" / "vlp-16-test-90deg-1-50-frames.pcap", None, cameras=False,
                        model="VLP-16")  # (its factory byte says HDL-32E)
    full = [k for k, c in enumerate(run.constraints) if c.points > 1000][:45]
    weak = [run.constraints[k].degenerate for k in full]
    horizontal = [w[:, np.abs(w[2]) < 0.8] for w in weak]
    assert all(h.shape[1] == 1 for h in horizontal)
    axis = np.mean([h[:, 0] * np.sign(h[0, 0]) for h in horizontal], 0)
    axis /= np.linalg.norm(axis)
    across = np.cross([0.0, 0.0, 1.0], axis)
    xyz = np.stack(run.poses)[full, :3, 3]
    xyz -= xyz.mean(0)
    along_rms, across_rms = np.sqrt(np.mean((xyz @ axis) ** 2)), np.sqrt(np.mean((xyz @ across) ** 2))
    print(f"\nreal VLP-16, still: flagged {np.round(axis, 2)}, scatter along {along_rms * 1e3:.1f} mm, "
          f"across {across_rms * 1e3:.1f} mm")
    assert along_rms > 3 * across_rms


def test_a_still_rig_keeps_its_corners(light):
    """Standing still, every camera's corners stay put: they are carried on to the next frames, not found again
    (the corridor walks above start with 1.5 s at rest and keep their figures)."""
    from mapping.odometry import Odometry, OdometryConfig
    from replay.streams import RecordingStreams

    streams = RecordingStreams(light.mcap, default_rig(3).rig)
    odometry = Odometry(OdometryConfig(), streams.rig.cameras)
    carried = 0
    for rotation in streams.rotations(resolved=False):
        before = odometry.visual.landmarks.get("cam_front") if odometry.visual.landmarks else None
        odometry.register(rotation.scan, lambda r=rotation: r.resolve().motion_frames)
        marks = odometry.visual.landmarks.get("cam_front")
        if odometry.visual.at_rest and before is not None:
            carried += 1
            assert marks.pixels is before.pixels and marks.stamp >= before.stamp  # the same corners, on in time
    assert carried >= 0.6 * len(odometry.trajectory.poses)


def _registrations(odometry) -> list[bool]:
    """Per scan the odometry registers from now on, whether it registered as a hold's check (the real
    registration, its calls counted)."""
    calls, begin = [], odometry.registration.begin

    def counted(*args, constraints=True):
        calls.append(not constraints)
        return begin(*args, constraints=constraints)

    odometry.registration.begin = counted
    return calls


def _held_run(mcap, config: OdometryConfig | None = None):
    """(the odometry, rotations held, scans registered) of a recording with the simulator's rig."""
    from mapping.odometry import Odometry
    from replay.streams import RecordingStreams

    streams = RecordingStreams(mcap, default_rig(3).rig)
    odometry = Odometry(config or OdometryConfig(), streams.rig.cameras)
    registered = _registrations(odometry)
    held = 0
    for rotation in streams.rotations(resolved=False):
        before = odometry.trajectory.poses[-1] if len(odometry.trajectory) else None
        pose = odometry.register(rotation.scan, lambda r=rotation: r.resolve().motion_frames)
        if odometry.step.held:
            held += 1
            assert np.array_equal(pose, before)
    return odometry, held, len(registered)


def test_a_still_rig_is_held_where_it_stands_and_not_registered_again(light):
    """Where the cameras see the scene stand still the pose is held in every direction, and the next scan
    registers only if the cameras see the rig move, or once a second as a check that ends the hold if the
    LiDAR saw the rig move: KISS-ICP's own answer wanders by millimetres a rotation at rest (13 mm in the
    still evaluation scene's 4 s before the hold)."""
    from mapping.evaluation import trajectory_error

    odometry, held, registered = _held_run(light.mcap)
    rotations = len(odometry.trajectory.poses)
    error = trajectory_error(odometry.trajectory.times, odometry.trajectory.poses, *true_trajectory(light.mcap))
    print(f"\nstill, 480 lx: {held} of {rotations} rotations held, {registered} registered; {error.line()}")
    assert held >= 0.8 * rotations and registered <= 0.2 * rotations
    assert error.ate_m < 0.002
    _, held, registered = _held_run(light.mcap, replace(OdometryConfig(), hold_check_every=3))
    assert registered >= rotations // 3 + 1 and held >= 0.8 * rotations  # checked every third rotation
    _, held, registered = _held_run(light.mcap, replace(OdometryConfig(), hold_check_m=0.0))
    assert held == 0 and registered == rotations  # a check that sees the LiDAR move ends (here: forbids) a hold


@pytest.fixture(scope="module")
def still_rotations(light):
    from replay.streams import RecordingStreams

    return list(RecordingStreams(light.mcap, default_rig(3).rig).rotations())


def _still_frames_over(still: list, walk, config: OdometryConfig, own_process: bool = False,
                       walk_frames_from_check: bool = False) -> list[tuple]:
    """Per rotation of `walk`: (its odometry step, whether its scan registered as a hold's check), with the
    frames of `still`'s rotations moved onto the walk's clock (cameras that see a still scene while the LiDAR
    moves), or from the first check on the walk's own frames (`walk_frames_from_check`)."""
    from mapping.odometry import Odometry
    from replay.streams import RecordingStreams

    rig = default_rig(3).rig
    odometry = Odometry(config, rig.cameras, own_process=own_process)
    checks = _registrations(odometry)
    steps = []
    try:
        for i, rotation in enumerate(RecordingStreams(walk.mcap, rig).rotations(resolved=False)):
            scene = still[min(i, len(still) - 1)]
            shift = rotation.scan.stamp - scene.scan.stamp

            def frames(rotation=rotation, scene=scene, shift=shift):
                if walk_frames_from_check and any(checks):
                    return rotation.resolve().motion_frames
                return {n: replace(f, stamp=f.stamp + shift) for n, f in scene.motion_frames.items()}

            before = len(checks)
            odometry.register(rotation.scan, frames)
            steps.append((odometry.step, any(checks[before:])))
    finally:
        odometry.close()
    return steps


def _held_runs(steps: list[tuple]) -> np.ndarray:
    """The lengths of the runs of held rotations."""
    held = np.array([step.held for step, _ in steps], int)
    return np.diff(np.flatnonzero(np.diff(np.r_[0, held, 0])).reshape(-1, 2), axis=1).ravel()


def test_a_check_that_sees_the_lidar_move_ends_the_hold_one_rotation_on(still_rotations, walk):
    """The cameras see a still scene (the still evaluation recording's frames) while the LiDAR's scans are
    the walk's, whose rig starts moving: the cameras hold the pose, and the check's registration, taken at
    the rotation after the check (nothing waits for it), ends the hold there; a check that lets the LiDAR
    wander a metre does not. In its own process the answer comes in a rotation or more later (before the next
    check at the latest: here after the walk's last rotation), and every rotation is answered all the same."""
    checked = replace(OdometryConfig(), hold_check_every=3)
    every = checked.hold_check_every
    steps = _still_frames_over(still_rotations, walk, checked)
    there = _still_frames_over(still_rotations, walk, checked, own_process=True)
    unchecked = _still_frames_over(still_rotations, walk, replace(checked, hold_check_m=1.0, hold_check_rad=1.0))
    for name, run in (("here", steps), ("own process", there), ("unchecked", unchecked)):
        print(f"{name}: {''.join(('C' if check else 'H') if step.held else '.' for step, check in run)}")
    assert any(check for _, check in steps) and _held_runs(steps).max() == every + 1  # the answer, a rotation on
    assert len(there) == len(steps) and any(check for _, check in there)
    assert every + 1 <= _held_runs(there).max() <= 2 * every + 1
    assert _held_runs(unchecked).max() > every + 1 and unchecked[-1][0].held  # held to the end


@pytest.mark.parametrize("own_process", [False, True])
def test_a_check_where_the_cameras_see_the_rig_move_takes_the_scans_whole_answer(still_rotations, walk,
                                                                                own_process):
    """A check registers its scan for the pose alone; where the cameras see the rig move at that very
    rotation (here: the still scene's frames until the first check, the walk's own from then on), the
    rotation is not held and takes what the scan constrains after all."""
    steps = _still_frames_over(still_rotations, walk, replace(OdometryConfig(), hold_check_every=3), own_process,
                               walk_frames_from_check=True)
    (check,) = [step for step, was_check in steps if was_check][:1]
    assert not check.held and check.constraints is not None and check.constraints.points > 0


def test_a_still_rig_in_the_dark_keeps_its_corners_despite_the_noise(field_dark):
    """At 0.5 lx the webcams' corners jitter by 0.1–0.4 px between frames of a still scene, more than a lit
    frame's rest test allows; a twist the tracks cannot tell from none counts as rest, so the corners are
    carried on (tracked from the same frame, not found again), and the rig stays where it is."""
    from mapping.odometry import Odometry, OdometryConfig
    from replay.streams import RecordingStreams

    streams = RecordingStreams(field_dark.mcap, default_rig(3, profile="field").rig)
    odometry = Odometry(OdometryConfig(), streams.rig.cameras)
    carried = 0
    for rotation in streams.rotations(resolved=False):
        odometry.register(rotation.scan, lambda r=rotation: r.resolve().motion_frames)
        carried += odometry.visual.at_rest
    travelled = np.linalg.norm(odometry.trajectory.poses[-1][:3, 3] - odometry.trajectory.poses[0][:3, 3])
    print(f"\nstill, 0.5 lx field: {carried} of {len(odometry.trajectory.poses)} rotations at rest, "
          f"moved {travelled * 1e3:.1f} mm")
    assert carried >= 0.3 * len(odometry.trajectory.poses) and travelled < 0.01
