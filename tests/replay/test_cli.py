"""The `litmap` command end to end, in a subprocess as a user runs it, on real captures."""

from __future__ import annotations

import json
from pathlib import Path

import dpkt
import numpy as np
import pytest
from litmap_cli import litmap

from recorder.velodyne import assemble_scans, get_model
from replay.export import read_ply
from replay.source import open_lidar

VLP16 = "vlp-16-test-90deg-1-50-frames.pcap"


def _rewrite_pcap(src: Path, dst: Path, keep) -> int:
    """Copy a capture keeping the records `keep(index, udp)` accepts; returns how many data packets it kept."""
    kept = 0
    with open(src, "rb") as f, open(dst, "wb") as out:
        writer = dpkt.pcap.Writer(out)
        for i, (ts, buf) in enumerate(dpkt.pcap.Reader(f)):
            udp = dpkt.ethernet.Ethernet(buf).data.data
            if keep(i, udp):
                writer.writepkt(buf, ts)
                kept += udp.dport == 2368
    return kept


def test_help_everywhere() -> None:
    out = litmap("--help").stdout
    for command in ("import", "info", "export", "bench"):
        assert command in out
        assert "Usage:" in litmap(command, "--help").stdout


def test_the_replays_resolutions_are_the_streams() -> None:
    """The command line spells the resolutions itself (importing the replay's streams would slow every
    command's start): they must be the streams', with their default."""
    from replay.cli import main
    from replay.streams import REPLAY_RESOLUTION, RESOLUTIONS

    option = next(p for p in main.commands["replay"].params if p.name == "resolution")
    assert set(option.type.choices) == set(RESOLUTIONS) and option.default == REPLAY_RESOLUTION
    assert "--resolution" in litmap("replay", "--help").stdout


def test_import_info_export_real_capture(shared_data: Path, tmp_path: Path) -> None:
    pcap = shared_data / "velodyne" / VLP16
    mcap = tmp_path / "vlp16.mcap"
    result = litmap("import", pcap, "-o", mcap, "--model", "vlp16")
    assert "1902 data packets" in result.stdout and not result.stderr
    unlabelled = litmap("import", pcap, "-o", tmp_path / "as_recorded.mcap")  # the early-firmware product byte
    assert unlabelled.stderr.count("\n") == 1 and unlabelled.stderr.startswith("litmap: warning: "), unlabelled.stderr
    assert "product byte 0x21 says HDL-32E, but the packet rate fits VLP-16 or Puck Hi-Res" in unlabelled.stderr
    info = json.loads(litmap("info", mcap, "--json").stdout)
    lidar = info["lidar"]
    assert lidar["packets"] == 1902 and lidar["model"] == "VLP-16" and lidar["return_mode"] == "strongest"
    assert lidar["rotation_hz"] == pytest.approx(19.98, abs=0.05)  # "about 20 Hz spin"
    assert lidar["packet_rate_hz"] == pytest.approx(754, abs=2)
    assert lidar["estimated_lost_packets"] == 0
    assert info["topics"]["/velodyne_position"]["messages"] == 367
    assert "note" not in lidar
    text = litmap("info", pcap).stdout
    assert "fits VLP-16 or Puck Hi-Res, not HDL-32E" in text  # the early-firmware product byte

    out = tmp_path / "frames"
    litmap("export", mcap, "-o", out)
    files = sorted(out.glob("frame_*.npz"))
    raw, stamps = next(open_lidar(pcap).batches())
    scans = list(assemble_scans(raw, stamps, get_model("VLP-16")))
    assert len(files) == len(scans) == 51
    for path, scan in zip(files, scans):
        with np.load(path) as frame:
            assert set(frame.files) >= {"xyz", "intensity", "ring", "time", "return_type"}
            np.testing.assert_array_equal(frame["xyz"], scan.xyz)
            np.testing.assert_array_equal(frame["time"], scan.time)
    ply_dir = tmp_path / "ply"
    litmap("export", pcap, "-o", ply_dir, "--model", "VLP-16", "--format", "ply")
    vertices = read_ply(ply_dir / "frame_00003.ply")
    with np.load(files[3]) as frame:
        np.testing.assert_array_equal(vertices["x"], frame["xyz"][:, 0])
        np.testing.assert_array_equal(vertices["ring"], frame["ring"])
    csv_dir = tmp_path / "csv"
    litmap("export", pcap, "-o", csv_dir, "--model", "VLP-16", "--format", "csv")
    table = np.loadtxt(csv_dir / "frame_00003.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(table[:, :3], vertices[["x", "y", "z"]].tolist(), atol=1e-4)


def test_info_counts_lost_packets(shared_data: Path, tmp_path: Path) -> None:
    """Drop 7 data packets in two gaps: the estimate from azimuth and timestamp continuity finds all 7."""
    pcap = tmp_path / "lossy.pcap"
    data_index = iter(range(10**9))
    dropped = set(range(200, 203)) | set(range(900, 904))
    _rewrite_pcap(shared_data / "velodyne" / VLP16, pcap,
                  lambda i, udp: udp.dport != 2368 or next(data_index) not in dropped)
    lidar = json.loads(litmap("info", pcap, "--json", "--model", "VLP-16").stdout)["lidar"]
    assert lidar["packets"] == 1902 - 7
    assert lidar["lost_packets_by_timestamp"] == 7 and lidar["lost_packets_by_azimuth"] == 7
    assert lidar["estimated_lost_packets"] == 7


def test_truncated_capture_keeps_everything_before_the_cut(shared_data: Path, tmp_path: Path) -> None:
    src = shared_data / "velodyne" / VLP16
    cut = tmp_path / "cut.pcap"
    data = src.read_bytes()
    cut.write_bytes(data[: len(data) // 2 + 500])
    result = litmap("export", cut, "-o", tmp_path / "out", "--model", "VLP-16")
    assert "truncated" in result.stderr.lower() or "cut" in result.stderr.lower()
    frames = sorted((tmp_path / "out").glob("*.npz"))
    points = sum(len(np.load(f)["time"]) for f in frames)
    # the same packets read by dpkt up to the last complete record
    kept = []
    with open(cut, "rb") as f:
        reader = dpkt.pcap.Reader(f)
        try:
            for _, buf in reader:
                udp = dpkt.ethernet.Ethernet(buf).data.data
                if udp.dport == 2368 and len(udp.data) == 1206:
                    kept.append(bytes(udp.data))
        except (dpkt.NeedData, ValueError):
            pass
    raw = np.frombuffer(b"".join(kept), np.uint8).reshape(-1, 1206)
    expected = sum(len(s) for s in assemble_scans(raw, np.arange(len(raw)) * 0.0013, get_model("VLP-16")))
    assert points == expected > 0


def test_errors_are_one_line(shared_data: Path, tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.pcap"
    garbage.write_bytes(b"this is not a capture at all" * 10)
    for args in (
        ("info", garbage),
        ("export", shared_data / "velodyne" / VLP16, "-o", tmp_path / "x"),  # product byte lies
        ("export", shared_data / "velodyne" / VLP16, "-o", tmp_path / "x", "--model", "HDL-64E"),
        ("import", garbage, "-o", tmp_path / "g.mcap"),
    ):
        result = litmap(*args, ok=False)
        assert result.returncode == 2
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith("litmap: error:"), result.stderr
    assert "pass --model" in litmap(*("export", shared_data / "velodyne" / VLP16, "-o", tmp_path / "x"),
                                    ok=False).stderr


def test_a_model_the_packets_cannot_be_is_refused_however_it_is_named(shared_data: Path, tmp_path: Path) -> None:
    """16 lasers fire a packet every 1327 µs, 32 every 553–664 µs: a model of the other kind would decode
    the stream into the wrong geometry, so it is refused from the flag and from the recording's metadata."""
    pcap, monterey = shared_data / "velodyne" / VLP16, shared_data / "velodyne" / "monterey-first-100-packets.pcap"
    for wrong in ("VLP-32C", "HDL-32E"):
        line = _one_error_line(litmap("export", pcap, "-o", tmp_path / wrong, "--model", wrong, ok=False))
        assert line.endswith(f"the packet rate fits VLP-16 or Puck Hi-Res, not --model {wrong}"), line
        assert not (tmp_path / wrong).exists()
    line = _one_error_line(litmap("export", monterey, "-o", tmp_path / "m", "--model", "VLP-16", ok=False))
    assert line.endswith("the packet rate fits HDL-32E, not --model VLP-16"), line
    mislabelled = tmp_path / "mislabelled.mcap"
    told = litmap("import", pcap, "-o", mislabelled, "--model", "VLP-32C")  # kept as told, with a warning
    assert told.stderr.startswith("litmap: warning: ") and told.stderr.count("\n") == 1, told.stderr
    line = _one_error_line(litmap("replay", mislabelled, "-o", tmp_path / "out.rrd", ok=False))
    assert "the recording says VLP-32C, but the packet rate fits VLP-16 or Puck Hi-Res; pass --model" in line
    assert not (tmp_path / "out.rrd").exists()
    assert "(model VLP-16, from --model)" in litmap("export", mislabelled, "-o", tmp_path / "ok", "--model",
                                                    "VLP-16").stdout


def _one_error_line(result) -> str:
    lines = [line for line in result.stderr.splitlines() if line.strip() and "warning" not in line]
    assert result.returncode == 2 and len(lines) == 1 and lines[0].startswith("litmap: error:"), result.stderr
    return lines[0]


def test_bad_values_and_files_get_one_line_and_leave_nothing(shared_data: Path, tmp_path: Path) -> None:
    """Values and files that once gave an internal error, a raw errno, or a silent success with nothing (or
    the wrong thing) written."""
    rec = tmp_path / "lidar.mcap"
    litmap("sim", "record", rec, "--duration", "0.3", "--cameras", "none")
    before = rec.read_bytes()
    checks = [
        (("export", rec, "-o", tmp_path / "x", "--cut-angle", "inf"), "'--cut-angle': expected a finite number"),
        (("export", rec, "-o", tmp_path / "x", "--cut-angle", "360"), "'--cut-angle': must be less than 360"),
        (("sim", "record", tmp_path / "s.mcap", "--duration", "nan"), "'--duration': expected a finite number"),
        (("sim", "record", rec, "--duration", "0.2", "--cameras", "none"), "already exists; pass --force"),
        (("sim", "live", "--duration", "inf"), "'--duration': expected a finite number"),
        (("sim", "boards", "--camera", "cam_left", "--count", "-3", tmp_path / "b"), "'--count'"),
        (("replay-udp", rec, "--port", "70000"), "'--port'"),
        (("replay-udp", rec, "--host", "no.such.host.invalid"), "--host: cannot send to 'no.such.host.invalid'"),
        (("replay-udp", rec, "--rate", "nan"), "--rate: must be a positive number"),
        (("view", rec), "is not a Rerun recording"),
        (("replay", rec, "-o", tmp_path / "w.rrd", "--start", "50", "--export", tmp_path / "w.ply"),
         "no LiDAR rotation to replay in the window asked for (--start 50 s)"),
        (("replay", rec, tmp_path / "." / "lidar.mcap", "-o", tmp_path / "w.rrd"), "lidar.mcap is given twice"),
    ]
    from calib.rig import save_rig
    from recorder.sim import default_rig

    rig = tmp_path / "four.yaml"
    save_rig(default_rig(0).rig, rig)
    checks += [
        (("calib", "check", rec, "--rig", rig, "--report", tmp_path / "r"),
         "(cam_front: no image topic in the recording;"),
        (("calib", "refine", rec, "-o", tmp_path / "r.yaml"), "the rig has no camera with intrinsics and a mounting"),
    ]
    text = tmp_path / "notes.jpg"
    text.write_text("not a photo")
    checks.append((("enhance", text, "-o", tmp_path / "e"), "no frame could be read, nothing written"))
    boards = tmp_path / "boards"
    boards.mkdir()
    for name in ("left01.jpg", "left02.jpg"):
        (boards / name).write_bytes((shared_data / "checkerboard_opencv" / name).read_bytes())
    photo = (boards / "left01.jpg").read_bytes()
    checks.append((("calib", "intrinsics", "--camera", "left", boards, "--board", "10x7", "--square", "0.025",
                    "-o", tmp_path / "i.yaml", "--camera-info", boards / "left01.jpg"),
                   "--camera-info names the input"))
    checks.append((("calib", "intrinsics", "--camera", "bad name", boards, "--board", "10x7", "--square", "0.025",
                    "-o", tmp_path / "i.yaml"), "--camera 'bad name': camera names become topics"))
    for args, expected in checks:
        line = _one_error_line(litmap(*args, ok=False))
        assert expected in line, (args, line)
    assert rec.read_bytes() == before and (boards / "left01.jpg").read_bytes() == photo
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == ["boards", "four.yaml", "lidar.mcap", "lidar.rig.yaml", "lidar.truth.npz", "lidar.truth.yaml",
                    "notes.jpg"], left
