"""Round trips through the MCAP recording layout, checked against mcap_ros2's own CDR codec."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory

from recorder.recording import (
    VELODYNE_SCAN,
    VELODYNE_SCAN_DEF,
    DiagnosticStatus,
    RecordingError,
    RecordingReader,
    RecordingWriter,
    decode_velodyne_scan,
    encode_velodyne_scan,
    recover_recording,
)

T0 = 1_700_000_000_123_456_789


def _scans(rng: np.random.Generator, n_scans: int, per_scan: int) -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    t = T0
    for _ in range(n_scans):
        n = int(rng.integers(1, per_scan + 1))
        stamps = t + np.cumsum(rng.integers(100_000, 2_000_000, n)).astype(np.int64)
        t = int(stamps[-1])
        out.append((rng.integers(0, 256, (n, 1206), dtype=np.uint8), stamps))
    return out


def test_velodyne_cdr_matches_mcap_ros2(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    for frame_id in ("velodyne", "", "abc", "lidar_top_7"):
        packets, stamps = _scans(rng, 1, 7)[0]
        ours = encode_velodyne_scan(packets, stamps, int(stamps[-1]), frame_id)
        msg = {
            "header": {
                "stamp": {"sec": int(stamps[-1]) // 10**9, "nanosec": int(stamps[-1]) % 10**9},
                "frame_id": frame_id,
            },
            "packets": [
                {"stamp": {"sec": int(s) // 10**9, "nanosec": int(s) % 10**9}, "data": p.tobytes()}
                for p, s in zip(packets, stamps, strict=True)
            ],
        }
        theirs = serialize_dynamic(VELODYNE_SCAN, VELODYNE_SCAN_DEF)[VELODYNE_SCAN](msg)
        assert ours == theirs
        p2, s2, h, f = decode_velodyne_scan(theirs)
        assert np.array_equal(p2, packets) and np.array_equal(s2, stamps)
        assert (h, f) == (int(stamps[-1]), frame_id)


def test_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    scans = _scans(rng, 40, 60)
    path = tmp_path / "rec.mcap"
    jpegs = [rng.integers(0, 256, int(rng.integers(100, 5000)), dtype=np.uint8).tobytes() for _ in range(5)]
    pos = [(rng.integers(0, 256, 512, dtype=np.uint8).tobytes(), T0 + i * 1_000_000) for i in range(9)]
    meta = {"rig": "cameras:\n  - name: front\n", "recorder_version": "0.1.0", "lidar_model": "VLP-16"}
    K = np.array([[500.0, 0, 320.5], [0, 501.0, 240.25], [0, 0, 1]])
    with RecordingWriter(path, chunk_size=64 * 1024, metadata=meta) as w:
        for i, (p, s) in enumerate(scans):
            w.write_velodyne_scan(p, s, log_time_ns=int(s[-1]) + 5)
            if i < len(jpegs):
                w.write_compressed_image(
                    "front" if i % 2 else "rear", jpegs[i], T0 + i, log_time_ns=T0 + i + 7
                )
        for d, t in pos:
            w.write_position_packet(d, t)
        w.write_camera_info("front", 640, 480, K, [-0.1, 0.01, 0.001, -0.002, 0.0], "plumb_bob", T0)
        w.write_diagnostics(T0, [DiagnosticStatus("lidar", 1, "drops", "vlp16", {"rate": "754.2"})])

    with RecordingReader(path) as r:
        assert not r.truncated and r.problem is None
        got = list(r.velodyne_messages())
        assert len(got) == len(scans)
        for (p, s), (gp, gs, lt) in zip(scans, got, strict=True):
            assert gp.dtype == np.uint8 and np.array_equal(gp, p)
            assert np.array_equal(gs, s) and lt == int(s[-1]) + 5
        allp, alls = r.velodyne_packets()
        assert allp.shape == (sum(len(s) for _, s in scans), 1206)
        assert list(r.position_packets()) == pos
        assert r.cameras() == ["front", "rear"]
        imgs = list(r.images())
        assert sorted(i.data for i in imgs) == sorted(jpegs)
        assert {(i.camera, i.stamp_ns, i.log_time_ns - i.stamp_ns, i.format) for i in imgs} == {
            ("front" if i % 2 else "rear", T0 + i, 7, "jpeg") for i in range(5)
        }
        (info,) = list(r.camera_infos("front"))
        assert (info.width, info.height, info.distortion_model) == (640, 480, "plumb_bob")
        assert np.array_equal(info.K, K) and np.allclose(info.D, [-0.1, 0.01, 0.001, -0.002, 0.0])
        assert r.metadata()["litmap"] == meta
        summ = r.summary()
        vt = summ.topics["/velodyne_packets"]
        assert (vt.schema_name, vt.message_count) == ("velodyne_msgs/msg/VelodyneScan", 40)
        assert (
            vt.first_log_time_ns == int(scans[0][1][-1]) + 5
            and vt.last_log_time_ns == int(scans[-1][1][-1]) + 5
        )
        assert summ.topics["/velodyne_position"].message_count == 9
        assert summ.topics["/front/image_raw/compressed"].message_count == 2
        assert summ.topics["/diagnostics"].schema_name == "diagnostic_msgs/msg/DiagnosticArray"

    # mcap's own reader with mcap_ros2's decoder sees the same values (what Foxglove / ros2 bag would read)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = [m for _, ch, _, m in reader.iter_decoded_messages(topics=["/velodyne_packets"])]
    assert len(decoded) == 40
    for (p, s), m in zip(scans, decoded, strict=True):
        assert [bytes(x.data) for x in m.packets] == [row.tobytes() for row in p]
        assert [x.stamp.sec * 10**9 + x.stamp.nanosec for x in m.packets] == s.tolist()
        assert m.header.frame_id == "velodyne"
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        (diag,) = [m for _, _, _, m in reader.iter_decoded_messages(topics=["/diagnostics"])]
    assert diag.status[0].level == 1 and diag.status[0].values[0].value == "754.2"

    rerun = Path(__file__).resolve().parents[2] / ".venv" / "bin" / "rerun"
    rerun_cli = str(rerun) if rerun.exists() else shutil.which("rerun")
    if rerun_cli:
        res = subprocess.run(
            [rerun_cli, "mcap", "check", str(path)],
            capture_output=True,
            text=True,
            timeout=120,
            env={**os.environ, "RERUN_ANALYTICS": "false"},
        )
        assert res.returncode == 0, res.stdout + res.stderr


def test_truncated_recording_keeps_complete_messages(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    scans = _scans(np.random.default_rng(3), 300, 30)
    with RecordingWriter(full, chunk_size=32 * 1024, compression="zstd") as w:
        for p, s in scans:
            w.write_velodyne_scan(p, s)
    blob = full.read_bytes()
    # where each chunk record ends and how many messages it holds, from the finalised file
    with RecordingReader(full) as r:
        chunk_ends = [(u.offset + 9 + u.length, u) for u in r._index.units]
        per_chunk = [
            sum(1 for op, _ in r._unit_records(u) if op == 0x05) for u in r._index.units
        ]
    assert sum(per_chunk) == 300 and len(per_chunk) > 20
    for cut in (
        len(blob) - 1,
        chunk_ends[-1][0],
        chunk_ends[len(chunk_ends) // 2][0] + 3,
        chunk_ends[5][0] - 100,
        chunk_ends[0][0] - 7,
        4000,
        100,
    ):
        part = tmp_path / f"cut{cut}.mcap"
        part.write_bytes(blob[:cut])
        complete = sum(n for (end, _), n in zip(chunk_ends, per_chunk, strict=True) if end <= cut)
        with RecordingReader(part) as r:
            got = list(r.velodyne_messages())
            assert r.truncated and r.problem and str(part) in r.problem and "\n" not in r.problem
        assert len(got) >= complete
        for (p, s), (gp, gs, _lt) in zip(scans, got, strict=False):
            assert np.array_equal(gp, p) and np.array_equal(gs, s)
        # the summary of a cut file agrees with what iteration returns
        with RecordingReader(part) as r:
            if got:
                assert r.summary().topics["/velodyne_packets"].message_count == len(got)
        if cut == chunk_ends[len(chunk_ends) // 2][0] + 3:
            out = tmp_path / "recovered.mcap"
            res = recover_recording(part, out)
            assert res.messages == len(got) and res.truncated
            with RecordingReader(out) as r:
                assert not r.truncated and len(list(r.velodyne_messages())) == len(got)


def test_not_mcap(tmp_path: Path) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"hello world, definitely not an mcap file")
    with pytest.raises(RecordingError) as ei:
        RecordingReader(bad)
    assert str(bad) in str(ei.value) and "\n" not in str(ei.value)


def test_many_messages_round_trip_in_order(tmp_path: Path) -> None:
    """200 VelodyneScan messages of 150 packets come back complete and in order (speed: `litmap bench recording`)."""
    rng = np.random.default_rng(4)
    packets = rng.integers(0, 64, (150 * 200, 1206), dtype=np.uint8)  # low-entropy payloads like real returns
    stamps = T0 + np.arange(len(packets), dtype=np.int64) * 1_326_000
    path = tmp_path / "many.mcap"
    with RecordingWriter(path) as w:
        for i in range(200):
            w.write_velodyne_scan(packets[i * 150 : (i + 1) * 150], stamps[i * 150 : (i + 1) * 150])
    with RecordingReader(path) as r:
        got_packets, got_stamps = r.velodyne_packets()
    assert got_packets.tobytes() == packets.tobytes()
    np.testing.assert_array_equal(got_stamps, stamps)


def test_a_second_reader_takes_the_first_ones_scan_until_the_file_changes(tmp_path: Path) -> None:
    """`RecordingReader(path, index=other.index)` reads what a reader of its own reads, without walking the
    file again; once the file has changed (a recording still being written, cut or damaged since) it walks
    it afresh and sees what is there now."""
    path = tmp_path / "rec.mcap"
    scans = _scans(np.random.default_rng(5), 120, 30)
    with RecordingWriter(path, chunk_size=32 * 1024, compression="zstd") as w:
        for p, s in scans:
            w.write_velodyne_scan(p, s)
    with RecordingReader(path) as first:
        own = list(first.velodyne_messages())
        with RecordingReader(path, index=first.index) as second:
            assert second.index is not first.index and second.index.units is first.index.units  # not scanned again
            shared = list(second.velodyne_messages())
            assert second.index.file is not first.index.file  # each reads through its own file handle
        assert len(shared) == len(own) == 120
        for (p, s, t), (sp, ss, st) in zip(own, shared, strict=True):
            assert np.array_equal(p, sp) and np.array_equal(s, ss) and t == st
        other = tmp_path / "other.mcap"
        other.write_bytes(path.read_bytes())
        with pytest.raises(ValueError, match="other.mcap"):
            RecordingReader(other, index=first.index)  # a scan is of one file
        blob = path.read_bytes()
        path.write_bytes(blob[: len(blob) // 2])  # the file cut since the first reader scanned it
        with RecordingReader(path, index=first.index) as third:
            assert third.index.units is not first.index.units and third.truncated and third.problem
            assert 0 < len(list(third.velodyne_messages())) < 120


def _fork_count(path: str, queue) -> None:
    with RecordingReader(path) as r:
        queue.put(sum(1 for _ in r.velodyne_messages()))


def test_chunks_read_ahead_read_as_in_place_damage_included(tmp_path: Path) -> None:
    """Each chunk after the first is loaded (read, decompressed, checked) on a thread while the one before is
    taken apart: what comes out is what mcap's own reader reads, less the one damaged chunk, which is reported
    by its offset as when it was read in place; two readers of one file interleave; a reader closed while a
    chunk loads closes its file; and a forked process (the simulator's workers) reads with a loader of its own."""
    import multiprocessing

    path = tmp_path / "rec.mcap"
    scans = _scans(np.random.default_rng(6), 150, 20)
    rng = np.random.default_rng(7)
    with RecordingWriter(path, chunk_size=32 * 1024, compression="zstd") as w:
        for p, s in scans:
            w.write_velodyne_scan(p, s, log_time_ns=int(s[-1]))
            w.write_compressed_image("front", rng.integers(0, 256, 3000, dtype=np.uint8).tobytes(), int(s[-1]),
                                     log_time_ns=int(s[-1]) + 1)
    with RecordingReader(path) as r:
        chunks = [u for u in r.index.units if u.is_chunk]
    assert len(chunks) > 20
    bad = chunks[len(chunks) // 2]
    blob = bytearray(path.read_bytes())
    blob[bad.offset + bad.length - 100] ^= 0xFF  # inside its compressed records: its CRC (or zstd) fails
    path.write_bytes(bytes(blob))
    with open(path, "rb") as f:  # mcap's reader reads the file as written, damage and all (it checks no CRC)
        theirs = [(ch.topic, m.log_time, bytes(m.data)) for _, ch, m in make_reader(f).iter_messages()
                  if not bad.start_ns <= m.log_time <= bad.end_ns]
    with RecordingReader(path) as lidar, RecordingReader(path, index=lidar.index) as camera:
        ours_lidar = lidar.messages(["/velodyne_packets"])
        ours_camera = camera.messages(["/front/image_raw/compressed"])
        got = []
        for a, b in zip(ours_lidar, ours_camera):  # side by side, as a replay reads its LiDAR and its frames
            got += [(m.topic, m.log_time_ns, bytes(m.data)) for m in (a, b)]
        got += [(m.topic, m.log_time_ns, bytes(m.data)) for m in [*ours_lidar, *ours_camera]]
        assert sorted(got) == sorted(theirs)
        for reader in (lidar, camera):
            assert list(reader.chunk_damage) == [bad.offset]
            assert reader.damaged and f"{bad.offset}" in reader.problem
    reader = RecordingReader(path)
    messages = reader.messages()
    for _ in range(3):
        next(messages)  # (the next chunk is loading now)
    reader.close()
    with pytest.raises(ValueError, match="closed file"):
        list(messages)  # read on after its close: the closed file, said as such
    context = multiprocessing.get_context("fork")
    queue = context.Queue()
    child = context.Process(target=_fork_count, args=(str(path), queue))
    child.start()
    try:
        child.join(timeout=30)
        assert child.exitcode == 0, "a forked process could not read the recording"
        assert queue.get(timeout=5) == sum(1 for t, *_ in theirs if t == "/velodyne_packets")
    finally:
        child.kill()
