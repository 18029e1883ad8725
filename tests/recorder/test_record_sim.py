"""Simulated LiDAR over UDP plus `testpattern:` cameras: every stream present at its rate, split files seamless."""

from __future__ import annotations

import queue
import time

import numpy as np
from record_harness import (
    PacedSender,
    RecorderProcess,
    free_udp_ports,
    read_packets,
    recorded_files,
    rig_file,
    topic_counts,
)

from recorder.record.writer import LIDAR, STOP, Writer
from recorder.recording import RecordingReader
from recorder.velodyne import synthetic_puck
from recorder.velodyne.health import stream_stats

K = [[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]]


def _cameras():
    return [
        {"name": "front", "source": "testpattern:front", "width": 320, "height": 240, "fps": 30, "K": K, "D": [0] * 5},
        # a pattern that reports its exposure, as a V4L2 device that gives one does
        {"name": "left", "source": "testpattern:left?exposure=0.008&gain=2.5", "width": 320, "height": 240,
         "fps": 15},
    ]


def test_lidar_and_two_cameras_at_their_rates(tmp_path):
    raw, _ = synthetic_puck(3.0)
    port, pos_port = free_udp_ports(2)
    rig = rig_file(tmp_path / "rig.yaml", port, pos_port, _cameras())
    rec = RecorderProcess(rig, tmp_path / "out")
    rec.wait_ready()
    sender = PacedSender(port, pos_port)
    sender.send(raw, 754.0, position=bytes(512))
    sender.close()
    assert rec.stop() == 0, rec.stderr
    files = recorded_files(tmp_path / "out")
    packets, stamps = read_packets(files)
    assert packets.tobytes() == raw[: sender.sent].tobytes()  # all of them, in order (rate: bench_recorder.py)
    assert np.all(np.diff(stamps) >= 0)
    with RecordingReader(files[0]) as r:
        front = np.array([i.stamp_ns for i in r.images("front")]) * 1e-9
        left_ns = [i.stamp_ns for i in r.images("left")]
        left = np.array(left_ns) * 1e-9
        infos = list(r.camera_infos("front"))
        diag = [m.log_time_ns for m in r.messages(["/diagnostics"])]
        scans = [len(s) for _p, s, _t in r.velodyne_messages()]
        positions = list(r.position_packets())
        exposures = list(r.exposures())
    for stamps_s, fps in ((front, 30), (left, 15)):
        stats = stream_stats(stamps_s)
        assert abs(stats["rate_hz"] - fps) < fps * 0.05, stats
        assert stats["estimated_dropped"] == 0, stats
    assert infos and infos[0].width == 320 and np.allclose(infos[0].K, K)
    periods = np.diff(diag[:-1]) * 1e-9  # the last one is written at stop
    assert len(periods) >= 2 and np.all(np.abs(periods - 1.0) < 0.2), periods
    assert np.median(scans) == 75 or abs(np.median(scans) - 75.4) < 2  # ~0.1 s of packets per VelodyneScan
    assert len(positions) == sender.positions_sent
    # each frame of the camera that reports its exposure has it, stamped as the frame; the other has none
    assert {e.camera for e in exposures} == {"left"}
    assert sorted(e.stamp_ns for e in exposures) == sorted(left_ns)
    assert all(e.exposure_s == 0.008 and e.gain == 2.5 for e in exposures)


def test_split_by_duration_is_seamless(tmp_path):
    raw, _ = synthetic_puck(3.5)
    port, pos_port = free_udp_ports(2)
    rig = rig_file(tmp_path / "rig.yaml", port, pos_port, _cameras()[:1])
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "rec_0000.mcap").write_bytes(b"an earlier session")  # must not be overwritten
    rec = RecorderProcess(rig, tmp_path / "out", "--split-duration", "1")
    rec.wait_ready()
    sender = PacedSender(port)
    sender.send(raw, 754.0)
    assert rec.stop() == 0, rec.stderr
    assert (tmp_path / "out" / "rec_0000.mcap").read_bytes() == b"an earlier session"
    files = recorded_files(tmp_path / "out")[1:]
    assert len(files) >= 3
    assert [f.name for f in files] == [f"rec_{i:04d}.mcap" for i in range(1, len(files) + 1)]
    packets, _ = read_packets(files)
    assert len(packets) == sender.sent, (rec.stdout, [f.name for f in files])
    assert packets.tobytes() == raw[: sender.sent].tobytes()  # nothing lost or doubled at the seams
    counts = [topic_counts([f]) for f in files]
    assert all(c.get("/front/camera_info", 0) >= 1 for c in counts)  # every file stands on its own
    frames = sum(c.get("/front/image_raw/compressed", 0) for c in counts)
    stamps = []
    for f in files:
        with RecordingReader(f) as r:
            stamps += [i.stamp_ns * 1e-9 for i in r.images("front")]
            assert r.metadata()["litmap"]["file_index"] == str(int(f.stem[-4:]))
    assert frames == len(stamps) and stream_stats(np.array(stamps))["estimated_dropped"] == 0


def test_a_writer_behind_its_queue_keeps_a_tenth_of_a_second_per_message(tmp_path):
    """A loaded machine leaves the writer a backlog; it must still write ~0.1 s of packets per message, not one
    packet each (which made the MCAP larger and the writer slower, and failed the rate test on CI)."""
    raw, _ = synthetic_puck(2.0)
    q = queue.SimpleQueue()
    start = time.time_ns() - 5_000_000_000  # the packets arrived seconds ago: the writer is behind
    for i, pkt in enumerate(raw):
        q.put((LIDAR, start + int(i / 754.0 * 1e9), pkt.tobytes()))
    q.put((STOP,))
    out = tmp_path / "out"
    out.mkdir()
    w = Writer(q, out, metadata={}, cameras=[], diagnostics=list, on_fatal=print)
    w.run()
    with RecordingReader(recorded_files(out)[0]) as r:
        sizes = np.array([len(s) for _p, s, _t in r.velodyne_messages()])
    assert sizes.sum() == len(raw)
    assert np.all(np.abs(sizes[:-1] - 75.4) <= 1), sizes  # 0.1 s at 754 packets/s, the last one a remainder
