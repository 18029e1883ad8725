"""Sync (DESIGN.md §5): the blur score holds in the dark, blurred and far-off frames are never used, a
missing camera costs only its own points, and the LiDAR's clock is mapped onto the host's."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from calib.camera import grey_image
from fusion.sync import BlurFilter, Candidate, blur_score, nearest_sharp
from recorder.recording import RecordingReader
from recorder.sim import default_rig, load_truth
from replay.pipeline import Pipeline
from replay.streams import RecordingStreams


def _scores(recording, camera):
    _, arrays = load_truth(recording)
    with RecordingReader(recording) as r:
        frames = list(r.images(camera))
    return ([blur_score(f.data) for f in frames], arrays[f"{camera}/blur_px"][: len(frames)],
            [f.stamp_ns * 1e-9 for f in frames], frames)


def test_sharp_dark_frames_pass_where_the_papers_rule_rejects_them(dark, light):
    for rec in (dark, light):
        for camera in ("cam_front", "cam_left", "cam_back", "cam_right"):
            scores, blur, stamps, frames = _scores(rec.mcap, camera)
            assert np.all(blur < 0.5)
            assert min(scores) >= 150, (rec.mcap.name, camera, min(scores))
            if rec is dark:  # the paper's variance of the Laplacian at full resolution: all below 150
                grey = cv2.imdecode(np.frombuffer(frames[0].data, np.uint8), cv2.IMREAD_GRAYSCALE)
                assert cv2.Laplacian(grey, cv2.CV_64F).var() < 150


def test_blurred_dark_frames_are_rejected(dark_walk):
    for camera in ("cam_front", "cam_left"):
        scores, blur, stamps, _ = _scores(dark_walk.mcap, camera)
        blur_filter = BlurFilter(150.0)
        verdict = np.array([blur_filter.sharp(t, s) for t, s in zip(stamps, scores)])
        print(camera, "blur px", np.round(blur[::6], 1), "score", np.round(scores[::6]), "sharp", verdict[::6])
        assert verdict[blur < 1.0].all()
        assert not verdict[blur > 12.0].any()
        assert blur.max() > 12.0


def test_webcam_frames_are_judged_against_their_own_sharp_level(field_light, dark_walk):
    """The field profile's webcams (ISP smoothing, JPEG) score their sharp, still frames below the threshold:
    judged against the threshold alone every one would be rejected as blurred. Against the camera's own
    best they pass, while an ideal camera's blurred frames still fail (the threshold is only ever lowered
    to a share of frames the camera has shown it can deliver)."""
    for camera in ("cam_front", "cam_left", "cam_back", "cam_right"):
        scores, blur, stamps, _ = _scores(field_light.mcap, camera)
        assert np.all(blur < 0.5) and max(scores) < 150, (camera, max(scores))  # sharp, yet below 150
        blur_filter = BlurFilter(150.0)
        assert all(blur_filter.sharp(t, s) for t, s in zip(stamps, scores)), camera
    scores, blur, stamps, _ = _scores(dark_walk.mcap, "cam_left")
    blur_filter = BlurFilter(150.0)
    verdict = np.array([blur_filter.sharp(t, s) for t, s in zip(stamps, scores)])
    assert verdict[blur < 1.0].all() and not verdict[blur > 12.0].any()
    late = BlurFilter(150.0)  # a camera seen blurred first is judged against that until it shows better
    assert late.sharp(0.0, 40.0) and late.sharp(0.1, 36.0) and late.sharp(0.2, 300.0) and not late.sharp(2.5, 40.0)


def test_nearest_sharp_frame_within_the_window():
    frames = [Candidate("c", 10.000, True), Candidate("c", 10.010, False), Candidate("c", 10.020, True)]
    assert nearest_sharp(frames, 10.006, 0.016).stamp == 10.000  # the nearer one is blurred: skipped
    assert nearest_sharp(frames[1:], 10.0, 0.016) is None  # 20 ms away: not used, even though sharp
    assert nearest_sharp(frames[2:], 10.005, 0.016).stamp == 10.020


def test_rotations_take_frames_within_16_ms(light):
    rig = default_rig(3).rig
    streams = RecordingStreams(light.mcap, rig=rig)
    rotations = list(streams.rotations())
    from fusion.sync import sweep_time

    offsets = []
    for rot in rotations:
        for name, frame in rot.frames.items():
            offsets.append(abs(frame.stamp - sweep_time(rot.scan, rig.camera(name))))
    assert max(offsets) <= rig.fusion.sync_window_s
    assert len(offsets) >= 4 * (len(rotations) - 1)
    # a window narrower than some of those offsets: those cameras go without, and say why
    window = float(np.median(offsets))
    narrow = replace(rig, fusion=replace(rig.fusion, sync_window_s=window))
    rotations = list(RecordingStreams(light.mcap, rig=narrow).rotations())
    reasons = [why for rot in rotations for why in rot.missing.values()]
    used = [abs(f.stamp - sweep_time(rot.scan, rig.camera(n))) for rot in rotations for n, f in rot.frames.items()]
    assert f"no frame within {window * 1e3:.0f} ms" in reasons and used and max(used) <= window


def test_frames_decoded_ahead_are_judged_by_the_motion_at_their_use(light):
    """A rotation's frames start decoding when it is read, while the rotation before is still in use: the
    blur score is left out or taken by whether the rig stood still when they are used, not when read."""
    streams = RecordingStreams(light.mcap, rig=default_rig(3).rig)
    streams.still = True
    rotations = streams.rotations(resolved=False)
    next(rotations).resolve()  # the second rotation is read (its frames decoding, unscored) before this one is given
    streams.still = False  # then the rig moves
    second = next(rotations).resolve()
    assert len(second.frames) == 4
    for frame in second.frames.values():
        assert frame.sharpness == blur_score(frame.image)
    streams.still = True  # and stands again: the third's frames, scored ahead, are taken as sharp, unscored
    streams.grey_scale = 0.5  # the odometry's tracking resolution: the fourth's frames come with it in grey
    third = next(rotations).resolve()
    assert len(third.frames) == 4 and all(f.sharpness is None for f in third.frames.values())
    fourth = next(rotations).resolve()
    for frame in fourth.frames.values():
        assert set(frame._greys) == {0.5}  # made where the frame decoded
        assert np.array_equal(frame.grey(0.5), grey_image(frame.image, 0.5))
    rotations.close()


def test_frames_decoded_at_half_size_measure_as_at_full_size(light):
    """Frames decoded at half their size (`RecordingStreams(frame_scale=0.5)`, the replay's default) by JPEG's own
    scaling: the same frames are chosen, and what is measured of them there holds: brightness, blur score (on
    the half-size image, which is what it is computed on anyway) and the odometry's grey image at half the
    camera's size."""
    rig = default_rig(3).rig
    full, half = RecordingStreams(light.mcap, rig=rig), RecordingStreams(light.mcap, rig=rig, frame_scale=0.5)
    for streams in (full, half):
        streams.grey_scale = 0.5
    pairs = [(a, b) for ra, rb in zip(full.rotations(), half.rotations())
             for a, b in zip(ra.frames.values(), rb.frames.values())]
    assert len(pairs) >= 8
    for a, b in pairs:
        assert (a.camera, a.stamp) == (b.camera, b.stamp) and b.scale == 0.5 and a.scale == 1.0
        assert b.image.shape == (a.image.shape[0] // 2, a.image.shape[1] // 2, 3)
        assert abs(a.brightness - b.brightness) < 0.002
        assert abs(blur_score(b.image, 0.5) / blur_score(a.image) - 1.0) < 0.1
        grey = b.grey(0.5)
        assert grey.shape == a.grey(0.5).shape and np.abs(grey.astype(int) - a.grey(0.5)).mean() < 1.5
        assert b.grey(0.25).shape == a.grey(0.25).shape


def test_a_missing_camera_leaves_its_points_uncoloured(light):
    rig = default_rig(3).rig
    cams = list(rig.cameras)
    cams[0] = replace(cams[0], name="cam_unplugged")  # the rig has it, the recording does not
    pipeline = Pipeline.open(light.mcap, rig=replace(rig, cameras=tuple(cams)))
    results = [c for c in pipeline.run() if len(c.rotation.frames) == 3]
    assert results
    for c in results:
        assert c.rotation.missing["cam_unplugged"] == "no image topic in the recording"
        assert c.stats.per_camera["cam_unplugged"] == 0
        assert 0.15 < c.stats.share("no_frame") < 0.3  # about a quarter of the view, counted
        assert c.stats.share("coloured") > 0.7


def test_the_lidar_clock_is_recovered(clock_lidar):
    truth, _ = load_truth(clock_lidar.mcap)
    streams = RecordingStreams(clock_lidar.mcap, rig=default_rig(4).rig.with_cameras([]))
    clock = streams.clock
    print(f"sensor clock offset {clock.offset_s * 1e3:.3f} ms (true {truth['lidar']['clock_offset_s'] * 1e3:.1f} ms "
          f"less 0.06 ms latency), drift {clock.drift_ppm:.2f} ppm (true {truth['lidar']['clock_drift_ppm']:.1f})")
    assert abs(clock.offset_s - truth["lidar"]["clock_offset_s"]) < 0.5e-3
    assert abs(clock.drift_ppm - truth["lidar"]["clock_drift_ppm"]) < 5.0
    # point times on the host clock: a firing's host time is its true time, within the fit's error
    epoch = truth["epoch_ns"] * 1e-9
    scan = next(iter(streams.scans()))
    receive = np.array([scan.stamp])  # the last packet's time, mapped
    assert abs(receive[0] - epoch - (scan.time.max() - epoch)) < 2e-3
    from recorder.sim.lidar import RECEIVE_LATENCY_S

    # a packet's first firing at true time t is stamped on the sensor clock at t(1+d)+offset; mapped back, t
    sensor_t = scan.time.min()
    assert sensor_t - epoch > -1e-3 and sensor_t - epoch < 0.1 + RECEIVE_LATENCY_S


def test_the_replay_reports_the_lidar_clock(clock_lidar, tmp_path):
    """`litmap replay`'s summary gives the clock fit it timed the points by (the one tested against the
    truth above), in its table and --json."""
    from replay.run import ReplaySummary, replay_recording

    rig = default_rig(4).rig.with_cameras([])
    clock = RecordingStreams(clock_lidar.mcap, rig=rig).clock
    summary = replay_recording([clock_lidar.mcap], tmp_path / "clock.rrd", rig=rig)
    assert summary.clock_offset_ms == clock.offset_s * 1e3 and summary.clock_drift_ppm == clock.drift_ppm
    assert summary.clock_scatter_ms == clock.residual_s * 1e3
    assert f"{summary.clock_offset_ms:+.2f} ms ahead of the host's, {summary.clock_drift_ppm:+.1f} ppm fast" \
        in summary.table()
    assert summary.as_dict()["clock_drift_ppm"] == summary.clock_drift_ppm
    assert "receive stamps (too few packets for a clock fit)" in ReplaySummary().table()


@pytest.mark.parametrize("jitter", [2e-3])
def test_clock_fit_shrugs_off_late_packets(jitter):
    from fusion.clock import fit_clock

    rng = np.random.default_rng(0)
    t = np.arange(0, 10, 1 / 754)
    sensor = 1000.0 + t * (1 + 25e-6) + 0.2
    host = 1000.0 + t + 5e-5 + rng.exponential(jitter, len(t))
    late = rng.random(len(t)) < 0.01
    host[late] += rng.uniform(0.01, 0.2, late.sum())  # the receive thread descheduled now and then
    clock = fit_clock(sensor, host)
    assert abs(clock.offset_s - (0.2 - 5e-5)) < 0.2e-3 and abs(clock.drift_ppm - 25.0) < 2.0


def test_a_cameras_latency_in_the_rig_brings_its_frames_back(field_light):
    """The field webcams stamp their frames 20–70 ms after capture; with a 16 ms window half the rotation ×
    camera pairs then find no frame. With each camera's latency in the rig (`latency_s`, measured as the
    README says) the stamps become capture times again and nearly every rotation has its frames."""
    from recorder.sim.profile import profile_of

    truth, arrays = load_truth(field_light.mcap)
    rig = default_rig(truth["seed"], profile=profile_of(truth)).rig
    latency = {c["name"]: c["field"]["latency_s"] for c in truth["cameras"]}
    timed = replace(rig, cameras=tuple(replace(c, latency_s=latency[c.name]) for c in rig.cameras))
    epoch = truth["epoch_ns"] * 1e-9
    share, off = {}, []
    for label, r in (("stamps", rig), ("latency", timed)):
        rotations = list(RecordingStreams(field_light.mcap, rig=r).rotations())
        slots = len(rotations) * len(r.cameras)
        share[label] = sum(str(why).startswith("no frame within") for rot in rotations
                           for why in rot.missing.values()) / slots
        if label == "latency":  # the frames' times are their captures' now
            for rot in rotations:
                for name, frame in rot.frames.items():
                    off.append(np.nanmin(np.abs(arrays[f"{name}/capture_t"] - (frame.stamp - epoch))))
    print(f"rotation × camera pairs with no frame within the window: {share['stamps']:.2f} by the stamps, "
          f"{share['latency']:.2f} with the latencies; frame time − capture: median {1e3 * np.median(off):.1f} ms")
    assert share["stamps"] > 0.3 and share["latency"] <= 0.15  # (a frame dropped, or jitter past the window)
    assert np.median(off) < 5e-3  # what is left is the stamps' jitter (σ 2–5 ms)
