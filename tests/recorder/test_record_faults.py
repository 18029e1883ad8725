"""The recorder under faults: kill -9 then recover, a camera that dies, bad input, low disk, lean imports."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time

import cv2
import numpy as np
from litmap_cli import ROOT, litmap
from record_harness import (
    PacedSender,
    RecorderProcess,
    free_udp_ports,
    read_packets,
    recorded_files,
    rig_file,
    topic_counts,
)

from recorder.recording import RecordingReader
from recorder.recording.schemas import EXPOSURE_TOPIC_SUFFIX
from recorder.velodyne import synthetic_puck
from recorder.velodyne.health import stream_stats

CAM = {"width": 320, "height": 240, "fps": 30}


def test_kill9_then_recover_loses_at_most_about_a_second(tmp_path):
    raw, _ = synthetic_puck(6.0)
    port, pos_port = free_udp_ports(2)
    rig = rig_file(tmp_path / "rig.yaml", port, pos_port,
                   [dict(CAM, name="front", source="testpattern:front"),
                    dict(CAM, name="rear", source="testpattern:rear")])
    rec = RecorderProcess(rig, tmp_path / "out")
    rec.wait_ready()
    sender = PacedSender(port)
    started = time.monotonic()
    thread = threading.Thread(target=sender.send, args=(raw, 754.0, 5.0))
    thread.start()
    time.sleep(3.5)
    rec.kill9()  # the sender keeps going: packets after the kill are not the recorder's to lose
    sent_at_kill, killed_after = sender.sent, time.monotonic() - started
    thread.join()
    broken = recorded_files(tmp_path / "out")[0]
    with RecordingReader(broken) as r:
        assert r.truncated
    fixed = tmp_path / "fixed.mcap"
    result = litmap("recover", broken, "-o", fixed)
    assert result.returncode == 0, result.stderr
    assert "cut short" in result.stdout and "/velodyne_packets" in result.stdout
    packets, _ = read_packets([fixed])
    lost = sent_at_kill - len(packets)
    assert packets.tobytes() == raw[: len(packets)].tobytes()  # an exact prefix of what was sent
    assert 0 <= lost <= 754 * 1.1, f"lost {lost} of {sent_at_kill} packets ({lost / 754:.2f} s)"
    counts = topic_counts([fixed])
    for cam in ("front", "rear"):  # cameras started with the recorder, ~0.5 s before the sender
        frames = counts[f"/{cam}/image_raw/compressed"]
        assert frames >= 30 * (killed_after - 1.1), (cam, frames, killed_after)
    with RecordingReader(fixed) as r:
        assert not r.truncated and "rig" in r.metadata()["litmap"]


def _video(path, frames: int, fps: float = 10.0):
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (160, 120))
    for i in range(frames):
        img = np.full((120, 160, 3), i * 10 % 255, np.uint8)
        out.write(img)
    out.release()
    return path


def test_camera_that_dies_leaves_other_streams_complete(tmp_path):
    raw, _ = synthetic_puck(3.0)
    port, pos_port = free_udp_ports(2)
    video = _video(tmp_path / "clip.avi", 12)
    cams = [dict(CAM, name="front", source="testpattern:front"),
            dict(CAM, name="left", source="testpattern:left?fail_after=20"),
            {"name": "file", "source": str(video), "width": 160, "height": 120, "fps": 10}]
    rig = rig_file(tmp_path / "rig.yaml", port, pos_port, cams)
    rec = RecorderProcess(rig, tmp_path / "out")
    rec.wait_ready()
    sender = PacedSender(port)
    sender.send(raw, 754.0)
    assert rec.stop() == 0, rec.stderr
    files = recorded_files(tmp_path / "out")
    packets, _ = read_packets(files)
    assert packets.tobytes() == raw.tobytes()
    counts = topic_counts(files)
    assert counts["/left/image_raw/compressed"] == 20
    assert counts["/file/image_raw/compressed"] == 12
    assert not any(t.endswith(EXPOSURE_TOPIC_SUFFIX) for t in counts)  # neither a file nor these patterns give one
    with RecordingReader(files[0]) as r:
        front = np.array([i.stamp_ns for i in r.images("front")]) * 1e-9
        diag = b"\n".join(bytes(m.data) for m in r.messages(["/diagnostics"]))
    stats = stream_stats(front)
    assert stats["time_span_s"] >= 3.0 and stats["estimated_dropped"] == 0, stats
    assert b"test pattern left failed after 20 frames" in diag
    assert b"clip.avi ended after 12 frames" in diag
    assert "litmap: warning: test pattern left failed after 20 frames" in rec.stderr
    assert "camera left:" in rec.stdout


def _one_error_line(result: subprocess.CompletedProcess, *needles: str) -> None:
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("litmap: error: "), result.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


def test_bad_rig_file(tmp_path):
    rig = tmp_path / "rig.yaml"
    rig.write_text("lidar: {data_port: 99999}\n")
    _one_error_line(litmap("record", "--rig", rig, "--out", tmp_path / "out", ok=False), "lidar.data_port")
    rig.write_text("cameras: [{name: a, width: 640, height: 480}]\n")
    _one_error_line(litmap("record", "--rig", rig, "--out", tmp_path / "out", ok=False), "cameras[0].fps")
    for text, needles in [
        ("fusion: {dark_treshold: 0.5}\n", ("fusion.dark_treshold: unknown field", "'dark_threshold'")),
        ("lidar: {sensor_ip: banana}\n", ("lidar.sensor_ip: expected an IP address",)),
        ("cameras: [{name: a, source: 'sim:a', width: 64, height: 48, fps: 30}]\n",
         ("cameras[0].source: sim:a is a camera of the simulated rig", "testpattern:a")),
        ("cameras: [{name: a, width: 64, height: 48, fps: 30}]\n", ("cameras[0].source: missing",)),
        ("cameras: [{name: a, source: 'testpattern:a?fail_after=x', width: 64, height: 48, fps: 30}]\n",
         ("cameras[0].source: test pattern options must be numbers",)),
        ("cameras: [{name: a, source: 'testpattern:a?exposure=-0.01', width: 64, height: 48, fps: 30}]\n",
         ("cameras[0].source: test pattern exposure and gain must be positive",)),
    ]:
        rig.write_text(text)
        _one_error_line(litmap("record", "--rig", rig, "--out", tmp_path / "out", ok=False), str(rig), *needles)
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_port_in_use(tmp_path):
    port, pos_port = free_udp_ports(2)
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", port))
    try:
        rig = rig_file(tmp_path / "rig.yaml", port, pos_port)
        _one_error_line(litmap("record", "--rig", rig, "--out", tmp_path / "out", ok=False), f"port {port}", "in use")
    finally:
        busy.close()
    assert not recorded_files(tmp_path / "out")


def test_unwritable_output_folder(tmp_path):
    port, pos_port = free_udp_ports(2)
    rig = rig_file(tmp_path / "rig.yaml", port, pos_port)
    (tmp_path / "file").write_text("not a folder")
    _one_error_line(litmap("record", "--rig", rig, "--out", tmp_path / "file" / "out", ok=False), "not writable")


def test_low_disk_stops_cleanly_with_a_finalised_file(tmp_path):
    port, pos_port = free_udp_ports(2)
    rig = rig_file(tmp_path / "rig.yaml", port, pos_port, [dict(CAM, name="front", source="testpattern:front")])
    result = litmap("record", "--rig", rig, "--out", tmp_path / "out", "--min-free", 1e12, "--duration", 10, ok=False)
    assert result.returncode != 0
    assert "disk nearly full" in result.stderr
    files = recorded_files(tmp_path / "out")
    with RecordingReader(files[-1]) as r:
        assert not r.truncated


HEAVY = "{'open3d', 'pycolmap', 'onnxruntime', 'kiss_icp', 'rerun', 'torch'}"


def _heavy_modules_after(code: str) -> str:
    code += f"\nprint('HEAVY', sorted({{m.split('.')[0] for m in sys.modules}} & {HEAVY}))\n"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert "Usage:" in result.stdout, result.stderr
    return result.stdout


def test_recorder_commands_import_no_processing_stack():
    out = _heavy_modules_after(
        "import sys\nfrom recorder.record.command import record\nimport recorder.record.session\n"
        "import recorder.record.player\ntry:\n    record.main(['--help'], prog_name='litmap record')\n"
        "except SystemExit:\n    pass")
    assert "HEAVY []" in out, out[-200:]


def test_litmap_record_help_imports_no_processing_stack():
    out = _heavy_modules_after(
        "import sys, runpy\nsys.argv = ['litmap', 'record', '--help']\n"
        "try:\n    runpy.run_module('replay.cli', run_name='__main__')\nexcept SystemExit:\n    pass")
    assert "HEAVY []" in out, out[-200:]


def test_replay_udp_rejects_bad_rate(tmp_path, shared_data):
    pcap = shared_data / "velodyne/vlp-16-test-90deg-1-50-frames.pcap"
    result = litmap("replay-udp", pcap, "--rate", "fast", ok=False)
    assert result.returncode != 0 and "--rate" in result.stderr


def test_foreign_packets_are_counted_and_ignored(tmp_path):
    raw, _ = synthetic_puck(0.5)
    port, pos_port = free_udp_ports(2)
    rig = rig_file(tmp_path / "rig.yaml", port, pos_port)
    rec = RecorderProcess(rig, tmp_path / "out", "--sensor-ip", "192.0.2.7", "--duration", 3)
    rec.wait_ready()
    PacedSender(port).send(raw, 2000.0)
    assert rec.finish() == 0, rec.stderr
    assert topic_counts(recorded_files(tmp_path / "out")).get("/velodyne_packets", 0) == 0
    with RecordingReader(recorded_files(tmp_path / "out")[0]) as r:
        diag = b"".join(bytes(m.data) for m in r.messages(["/diagnostics"]))
    assert b"foreign_packets" in diag and f"{len(raw)}".encode() in diag
