"""`litmap replay` end to end: a simulated walk with cameras in, a coloured map, a review `.rrd` and exports
out, each checked against the simulator's truth; recordings without cameras, with a camera missing, with
damaged messages or cut by a crash; the real VLP-16 capture."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from calib.rig import load_rig, save_rig
from mapping.evaluation import trajectory_error
from recorder.sim import default_rig
from recorder.sim.record import true_trajectory
from replay.export import read_tum
from tests.browser import screenshot
from tests.litmap_cli import litmap

RERUN = str(Path(sys.executable).with_name("rerun"))


def _replay(mcap: Path, out_dir: Path, *extra: object, rig: Path | None = None, ok: bool | None = True):
    out_dir.mkdir(parents=True, exist_ok=True)
    args = ["replay", mcap, "-o", out_dir / "out.rrd", "--json", *extra]
    if rig is not None:
        args += ["--rig", rig]
    result = litmap(*args, ok=ok)
    return (json.loads(result.stdout) if result.returncode == 0 else None), result


def _true_rig(seed: int, path: Path) -> Path:
    save_rig(default_rig(seed).rig, path)
    return path


@pytest.fixture(scope="module")
def walk_replay(walk, tmp_path_factory):
    """The short simulated walk with four cameras, replayed with the true rig, exporting everything."""
    out = tmp_path_factory.mktemp("walk_replay")
    rig = _true_rig(1, out / "true.rig.yaml")
    summary, result = _replay(walk.mcap, out, "--export", out / "map.ply", "--export", out / "map.las",
                              "--export", out / "traj.csv", rig=rig)
    return summary, out, result


def _plain_kiss_icp(mcap: Path) -> tuple[list[float], list[np.ndarray]]:
    """KISS-ICP's own pipeline with our settings on the same rotations: the anchor our odometry must match."""
    from kiss_icp.kiss_icp import KissICP

    from mapping.odometry import OdometryConfig
    from replay.streams import RecordingStreams

    icp = KissICP(OdometryConfig().kiss())
    times, poses = [], []
    for scan in RecordingStreams(mcap, rig=default_rig(1).rig.with_cameras([])).scans():
        icp.register_frame(np.array(scan.xyz, np.float64), np.array(scan.time, np.float64))
        times.append(float(scan.time.max()))
        poses.append(icp.last_pose.copy())
    return times, poses


def test_walk_trajectory_against_the_truth(walk, walk_replay):
    summary, out, _ = walk_replay
    times, poses = read_tum(out / "traj.csv")
    assert len(times) == summary["rotations"] == walk.rotations
    truth_t, truth_poses = true_trajectory(walk.mcap)
    ours = trajectory_error(times, poses, truth_t, truth_poses)
    plain = trajectory_error(*_plain_kiss_icp(walk.mcap), truth_t, truth_poses)
    print(f"walk {summary['recording_s']:.1f} s: ours {ours.line()}; plain KISS-ICP {plain.line()}")
    assert ours.distance_m > 0.25  # the rig walked (from a standstill)
    assert ours.ate_m <= plain.ate_m + 0.005
    assert ours.axis_rms_m[1] < 0.05 and ours.axis_rms_m[2] < 0.05  # across the corridor and up: constrained
    assert ours.ate_m < 0.05 < plain.ate_m  # along it KISS-ICP drifts from rest; the cameras see the walls go by
    assert summary["rotations_with_cameras"] >= summary["rotations"] - 2


def test_walk_is_coloured_and_counted(walk, walk_replay):
    summary, _, result = walk_replay
    assert summary["rotations"] == walk.rotations
    assert summary["points"] > 25_000 * walk.rotations
    assert summary["coloured"] / summary["points"] > 0.6  # some rotations lack a sharp, synchronised frame
    assert summary["frames_used"] > 2 * walk.rotations
    assert summary["skipped_messages"] == 0
    assert not summary["warnings"]
    assert set(summary["stage_ms"]) >= {"read_sync", "odometry", "decode_sync", "fusion", "map", "log"}
    assert summary["rrd_bytes"] == (Path(summary["exports"][0]).parent / "out.rrd").stat().st_size
    assert summary["frame_resolution"] == "half"  # the default, and the table says so
    from replay.run import ReplaySummary

    rows = ReplaySummary(frame_resolution="half").table().splitlines()
    assert any(r.startswith("frames read at ") and r.endswith(" half their size (--resolution full: as recorded)")
               for r in rows)


def test_map_colours_against_the_truth(light, tmp_path):
    """The still LIGHT recording: every voxel's colour against the surface's true colour where it lies."""
    from recorder.sim.scoring import map_colour_error

    rig = _true_rig(3, tmp_path / "true.rig.yaml")
    summary, _ = _replay(light.mcap, tmp_path, "--export", tmp_path / "map.ply", "--export", tmp_path / "traj.txt",
                         rig=rig)
    import open3d as o3d

    cloud = o3d.t.io.read_point_cloud(str(tmp_path / "map.ply"))
    xyz = cloud.point["positions"].numpy().astype(np.float64)
    rgb = cloud.point["colors"].numpy()
    times, _ = read_tum(tmp_path / "traj.txt")
    coloured = rgb.any(1)
    err = map_colour_error(light.mcap, xyz, rgb, times[0])
    print(f"map of LIGHT: {len(xyz)} voxels, {coloured.mean():.1%} coloured, median ΔE00 {np.median(err):.2f}")
    assert np.median(err) < 7.0
    assert len(xyz) == summary["map_points"]
    assert coloured.mean() > 0.95


def test_dark_frames_are_enhanced_where_the_points_land(field_dark):
    """The replay enhances a dark frame only in the band of rows its camera's points land in (a camera's
    first frame, and those the file shows, whole): the map's colours come out as with every frame enhanced
    whole, up to a level or two, on the still 0.5 lx field recording. Frames at half size (the default) colour
    within a CIEDE2000 unit of frames as recorded."""
    from replay.pipeline import Pipeline

    def coloured(shown, resolution="half"):
        pipeline = Pipeline.open(field_dark.mcap, enhance="on", resolution=resolution)
        pipeline.shown = shown
        steps = [(step.scan.rgb.copy(), step.scan.coloured.copy(), step.enhanced,
                  {n: step.frames[n].image for n in step.enhanced}, step.whole) for step in pipeline.run()]
        errors.append(np.median(np.concatenate([ciede2000(rgb[col] / 255.0, truth[col])
                                                for (rgb, col, *_), truth in zip(steps, truths)])))
        return steps, pipeline.enhancement

    from recorder.sim.scoring import ColourScorer, ciede2000
    from replay.streams import RecordingStreams

    scorer = ColourScorer(field_dark.mcap)
    truths = [scorer.truth(scan) for scan in RecordingStreams(field_dark.mcap).scans()]
    errors = []

    whole, _ = coloured(lambda name, stamp: True)
    band, stage = coloured(None)
    coloured(None, "full")
    assert len(whole) == len(band) >= 8
    assert len(stage.bands) == 4 and all(0.5 < s < 2.0 for s in stage.shares.values())
    diff, seen, in_band = [], set(), 0
    for (rgb_w, col_w, names_w, frames_w, _), (rgb_b, col_b, names_b, frames_b, whole_b) in zip(whole, band):
        assert names_w == names_b and np.array_equal(col_w, col_b)
        diff.append(np.abs(rgb_w[col_w].astype(int) - rgb_b[col_b]).max(axis=1))
        for name in names_b:  # a camera's first frame whole; later ones mostly in their band only
            top = stage.bands[name][0]
            above = np.abs(frames_w[name][:top].astype(int) - frames_b[name][:top]).mean()
            assert name in whole_b or name in seen, name
            assert (above < 3.0) == (name in whole_b), (name, above)  # the rows above: the network's or plain
            in_band += name not in whole_b
            seen.add(name)
    frames = sum(len(step[2]) for step in band)
    diff = np.concatenate(diff)
    print(f"{in_band} of {frames} frames enhanced in their band; {len(diff)} coloured points: colours against "
          f"whole frames mean {diff.mean():.2f} levels, {100 * (diff > 4).mean():.2f} % more than 4 levels "
          f"apart, at most {diff.max()}; median CIEDE2000 against the truth {errors[1]:.2f} (whole frames "
          f"{errors[0]:.2f}; frames at full resolution {errors[2]:.2f})")
    assert in_band >= frames // 2
    assert diff.mean() < 2.0 and (diff > 4).mean() < 0.1 and diff.max() <= 32
    assert errors[1] < errors[0] + 0.3
    assert errors[1] < errors[2] + 1.0


def test_rrd_verifies_and_holds_the_review_entities(walk_replay):
    _, out, _ = walk_replay
    verify = subprocess.run([RERUN, "rrd", "verify", str(out / "out.rrd")], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr[-2000:]
    stats = subprocess.run([RERUN, "rrd", "stats", str(out / "out.rrd")], capture_output=True, text=True)
    entities = {line.split(":")[0] for line in stats.stdout.splitlines() if line.startswith("/")}
    expected = {"/world/map", "/world/trajectory", "/world/rig", "/world/rig/lidar/scan", "/world/rig/lidar/by_camera",
                "/plots/share/coloured", "/plots/time/fusion"}
    expected |= {f"/world/rig/{c}/image" for c in ("cam_front", "cam_left", "cam_back", "cam_right")}
    expected |= {f"/plots/brightness/{c}/raw" for c in ("cam_front", "cam_left", "cam_back", "cam_right")}
    assert expected <= entities, sorted(expected - entities)
    assert any(e.startswith("/viewport") for e in entities)  # the default blueprint travels in the file
    assert "/world/rig/lidar/raw" not in entities  # raw scans only with --full


def test_exports_read_back_with_the_colours(walk_replay):
    import laspy
    import open3d as o3d

    summary, out, _ = walk_replay
    cloud = o3d.t.io.read_point_cloud(str(out / "map.ply"))
    xyz = cloud.point["positions"].numpy()
    rgb = cloud.point["colors"].numpy()
    las = laspy.read(str(out / "map.las"))
    assert len(xyz) == len(las.points) == summary["map_points"] > 1000
    las_xyz = np.column_stack([las.x, las.y, las.z])
    assert np.abs(las_xyz - xyz).max() < 0.001  # millimetre scale
    las_rgb = np.column_stack([las.red, las.green, las.blue]) // 257
    assert np.array_equal(las_rgb, rgb)
    coloured = rgb.any(1).mean()
    assert coloured > 0.5
    extent = xyz.max(0) - xyz.min(0)
    assert 1.5 < extent[1] < 4.0  # the corridor's width (2.4 m) across y, in metres


def test_geometry_only_without_cameras(walk_lidar, tmp_path):
    summary, result = _replay(walk_lidar.mcap, tmp_path, "--export", tmp_path / "map.laz")
    assert summary["rotations"] == walk_lidar.rotations
    assert summary["coloured"] == 0 and summary["map_points"] > 1000
    assert "geometry only" in result.stderr
    import laspy

    assert len(laspy.read(str(tmp_path / "map.laz")).points) == summary["map_points"]


def test_one_missing_camera_topic_leaves_the_others(calib_moving, tmp_path):
    """A recording with only cam_left and cam_back replayed with the four-camera rig."""
    rig = _true_rig(2, tmp_path / "true.rig.yaml")
    summary, result = _replay(calib_moving.mcap, tmp_path, rig=rig)
    assert summary["coloured"] > 0
    assert summary["frames_used"] >= calib_moving.rotations  # two cameras, most rotations
    assert "cam_front: coloured nothing (no image topic in the recording)" in result.stderr
    assert "cam_right: coloured nothing" in result.stderr
    assert "cam_left" not in result.stderr.replace("cam_left,", "")


def _rewrite(src: Path, dst: Path, edit) -> None:
    """Copy an MCAP message by message (schemas, channels, metadata kept), `edit(index, topic, data)` returning
    the bytes to write instead."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as f_in, open(dst, "wb") as f_out:
        reader = make_reader(f_in)
        writer = Writer(f_out)
        writer.start(profile="ros2", library="test")
        schemas, channels = {}, {}
        for k, (schema, channel, message) in enumerate(reader.iter_messages(log_time_order=False)):
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                               schemas[schema.id], channel.metadata)
            writer.add_message(channels[channel.id], message.log_time, edit(k, channel.topic, message.data),
                               message.publish_time, message.sequence)
        f_in.seek(0)
        for record in make_reader(f_in).iter_metadata():
            writer.add_metadata(record.name, record.metadata)
        writer.finish()


def test_damaged_messages_are_skipped_and_counted(walk, tmp_path):
    """A JPEG of garbage, an image message cut short and a LiDAR message cut short, mid-file."""
    rig = _true_rig(1, tmp_path / "true.rig.yaml")
    seen: dict[str, int] = {}

    def damage(k: int, topic: str, data: bytes) -> bytes:
        seen[topic] = seen.get(topic, 0) + 1
        n = seen[topic]
        if topic == "/cam_left/image_raw/compressed" and n == 12:
            return data[:-2000] + bytes(2000)  # a valid message whose JPEG is broken
        if topic == "/cam_front/image_raw/compressed" and n == 12:
            return data[:40]
        if topic == "/velodyne_packets" and n == 5:
            return data[:100]
        return data

    bad = tmp_path / "damaged.mcap"
    _rewrite(walk.mcap, bad, damage)
    summary, result = _replay(bad, tmp_path / "out", rig=rig)
    clean, _ = _replay(walk.mcap, tmp_path / "clean", rig=rig)
    assert summary["skipped_messages"] >= 2  # the two cut messages (the broken JPEG when it was a candidate)
    assert "skipped" in result.stderr
    assert summary["rotations"] >= clean["rotations"] - 1
    assert summary["frames_used"] >= clean["frames_used"] - 6  # a LiDAR message is a rotation: its 4 frames go
    per_rotation, per_frame = clean["coloured"] / clean["rotations"], clean["coloured"] / clean["frames_used"]
    assert summary["coloured"] >= clean["coloured"] - per_rotation - 2 * per_frame  # nothing more than the damage


def test_a_recording_cut_by_a_crash_replays_up_to_the_cut(walk, tmp_path):
    rig = _true_rig(1, tmp_path / "true.rig.yaml")
    cut = tmp_path / "cut.mcap"
    blob = walk.mcap.read_bytes()
    cut.write_bytes(blob[: int(len(blob) * 0.6)])
    summary, result = _replay(cut, tmp_path / "out", rig=rig)
    assert 0.3 * walk.rotations <= summary["rotations"] < walk.rotations
    assert summary["coloured"] > 0
    assert "cut" in result.stderr or "truncated" in result.stderr or "ends" in result.stderr


def test_real_vlp16_capture_replays_to_a_geometry_map(shared_data, tmp_path):
    pcap = shared_data / "velodyne" / "vlp-16-test-90deg-1-50-frames.pcap"
    summary, result = _replay(pcap, tmp_path, "--model", "VLP-16", "--export", tmp_path / "map.ply")
    assert summary["rotations"] >= 50
    assert summary["points"] > 500_000
    assert summary["coloured"] == 0 and summary["map_points"] > 5000
    assert "no rig file" in result.stderr


def test_bad_arguments_are_one_line(walk, tmp_path):
    r = litmap("replay", walk.mcap, "-o", tmp_path / "x.rrd", "--export", tmp_path / "map.xyz", ok=False)
    assert "--export" in r.stderr and ".ply" in r.stderr
    r = litmap("replay", walk.mcap, "-o", tmp_path / "x.rrd", "--start", "2", "--end", "1", ok=False)
    assert "--end" in r.stderr
    bad_rig = tmp_path / "bad.yaml"
    bad_rig.write_text("lidar: {model: VLP-99}\n")
    r = litmap("replay", walk.mcap, "-o", tmp_path / "x.rrd", "--rig", bad_rig, ok=False)
    assert "bad.yaml" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.rrd").exists()


def test_start_and_end_select_part_of_the_recording(walk, tmp_path):
    rig = _true_rig(1, tmp_path / "true.rig.yaml")
    summary, _ = _replay(walk.mcap, tmp_path, "--start", "0.3", "--end", "0.75", rig=rig)
    assert 3 <= summary["rotations"] <= 6


def test_the_rig_file_in_the_recording_is_used_by_default(walk, tmp_path):
    """The recording carries the nominal rig (uncalibrated colour, nominal mounting): replay uses it."""
    shutil.copy(walk.mcap, tmp_path / "walk.mcap")
    summary, _ = _replay(tmp_path / "walk.mcap", tmp_path / "out")
    assert summary["coloured"] > 0
    assert load_rig(walk.rig_yaml).cameras  # the nominal rig written beside it has the four cameras


def test_view_web_serves_the_replay_to_a_browser(walk_replay, chromium, tmp_path):
    """`litmap view --web` in headless Chromium: the page draws the recording (the coloured map and scan in
    the 3-D view, the camera images), not Rerun's empty welcome page. The viewer draws on a canvas, so the
    entity tree is checked in the file itself (test_rrd_verifies_and_holds_the_review_entities)."""
    import socket
    import time

    _, out, _ = walk_replay
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "replay.cli", "view", str(out / "out.rrd"), "--web", "--port",
                             str(port)], stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()
        url = next(w for w in line.split() if w.startswith("http://"))
        assert url.startswith(f"http://127.0.0.1:{port}/?url=")
        page = chromium.new_page(viewport={"width": 1280, "height": 800})
        shot, three_d, cameras = tmp_path / "view.png", 0.0, 0.0
        end = time.monotonic() + 180  # as the live view's test: the wasm compiles slowly under load
        while time.monotonic() < end:
            try:
                page.goto(url) if three_d == 0.0 and cameras == 0.0 and page.url == "about:blank" else None
            except Exception:  # the server may still be starting
                time.sleep(1)
                continue
            page.wait_for_timeout(2000)
            image = screenshot(page, shot, end)
            if image is None:
                continue
            three_d, cameras = _drawn(image[100:700, 250:750]), _coloured(image[100:450, 860:1270])
            if three_d > 0.05 and cameras > 0.03:
                break
        page.close()
    finally:
        proc.terminate()
        proc.wait(10)
    assert three_d > 0.05 and cameras > 0.03, (three_d, cameras, shot)  # the points, the four camera images
    time.sleep(1)
    left = subprocess.run(["pgrep", "-f", f"{out / 'out.rrd'} --serve-web"], capture_output=True, text=True)
    assert not left.stdout.strip(), "the Rerun server outlived `litmap view`"


def _drawn(image: np.ndarray) -> float:
    """Share of pixels darker than the 3-D view's light background (the map's and the scan's points)."""
    return float(np.mean(image.max(axis=-1) < 200))


def _coloured(image: np.ndarray) -> float:
    """Share of coloured pixels: Rerun's panels and an empty view are grey (under 1 %)."""
    rgb = image.astype(np.int16)
    return float(np.mean(rgb.max(axis=-1) - rgb.min(axis=-1) > 30))


def test_a_replay_walks_its_recording_once(walk, tmp_path, monkeypatch):
    """The replay reads a recording in several passes (the sensor model, the LiDAR clock over every packet,
    the rotations, the camera frames beside them), and every pass takes the file's structure from the one
    scan made when it was opened: a 5-minute recording's scan takes about a second here."""
    from recorder.recording.index import RecordIndex
    from replay.run import replay_recording

    scanned: list[Path] = []
    scan = RecordIndex._scan

    def counted(self) -> None:
        scanned.append(self.path)
        scan(self)

    monkeypatch.setattr(RecordIndex, "_scan", counted)
    summary = replay_recording([walk.mcap], tmp_path / "out.rrd", rig=load_rig(_true_rig(1, tmp_path / "rig.yaml")),
                               end_s=0.5)
    assert summary.rotations >= 4 and summary.coloured > 0
    assert scanned == [walk.mcap]


def test_frames_read_at_half_size_go_into_the_file_at_the_cameras_size(tmp_path):
    """An enhanced frame the replay read at half size is logged at its camera's size (`CameraFrame.image_at`),
    so that it lies under the camera's `Pinhole` as the recorded JPEG does; a frame as recorded goes as it is."""
    from calib.types import CameraFrame

    cam = default_rig(3).rig.cameras[0]
    half = np.random.default_rng(0).integers(0, 255, (cam.height // 2, cam.width // 2, 3), dtype=np.uint8)
    full = CameraFrame(cam.name, 0.0, half, scale=0.5).image_at(cam.width, cam.height)
    assert full.shape == (cam.height, cam.width, 3) and abs(float(full.mean()) - float(half.mean())) < 1.0
    same = np.zeros((cam.height, cam.width, 3), np.uint8)
    assert CameraFrame(cam.name, 0.0, same).image_at(cam.width, cam.height) is same


def test_a_file_replaced_after_it_was_opened_is_one_line_and_leaves_no_file_open(walk, tmp_path):
    """The second file of a split recording replaced by something else between opening the recording and
    reading its rotations: the reader says so in one line, and the readers already made are closed."""
    import os

    from recorder.recording import RecordingError
    from replay.streams import RecordingStreams

    first, second = tmp_path / "rec-000.mcap", tmp_path / "rec-001.mcap"
    shutil.copy(walk.mcap, first)
    shutil.copy(walk.mcap, second)
    streams = RecordingStreams([first, second], load_rig(_true_rig(1, tmp_path / "rig.yaml")))
    second.write_bytes(b"not a recording any more")
    before = len(os.listdir("/proc/self/fd"))
    with pytest.raises(RecordingError, match="rec-001.mcap") as err:
        next(streams.rotations())
    assert "\n" not in str(err.value)
    assert len(os.listdir("/proc/self/fd")) == before
