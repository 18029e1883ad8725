"""Property-based checks: random bytes and random valid-size packets through the decoder and the packet
validator (both backends), random bytes and random damage through the pcap / pcapng readers and the MCAP
reader, and the loss rule against streams with known drops, however they are batched."""

from __future__ import annotations

import struct
from pathlib import Path

import dpkt
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from recorder.imports import ImportReport
from recorder.imports.capture import CaptureError
from recorder.imports.pcap import iter_udp, velodyne_packets
from recorder.recording import RecordingError, RecordingReader, RecordingWriter
from recorder.velodyne import build_packets, decode_packets, get_model, synthetic_puck
from recorder.velodyne.health import LossCounter, header_fields
from recorder.velodyne.packet import VALID_PRODUCT_IDS, VALID_RETURN_MODES, PacketFields, check_packets

pytest.importorskip("numba")
FILES = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
MODEL = get_model("VLP-16")


def _decode_both(raw: np.ndarray):
    stamps = 1.7e9 + np.arange(len(raw)) * 0.0013
    fast, fast_problems = decode_packets(raw, MODEL, stamps, backend="numba")
    ref, problems = decode_packets(raw, MODEL, stamps, backend="numpy")
    assert fast_problems == problems
    for name in ("xyz", "time", "azimuth", "intensity", "packet"):
        assert np.ascontiguousarray(getattr(fast, name)).tobytes() == np.ascontiguousarray(getattr(ref, name)).tobytes()
    return ref, problems


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=0, max_size=1206 * 6))
def test_random_bytes_through_the_decoder(data: bytes) -> None:
    n = len(data) // 1206
    raw = np.frombuffer(data[: n * 1206], np.uint8).reshape(n, 1206)
    points, problems = _decode_both(raw)
    ok, _ = check_packets(PacketFields(raw))
    assert problems.count == n - int(ok.sum())
    assert set(np.unique(points.packet).tolist()) <= set(np.flatnonzero(ok).tolist())


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 20))
def test_random_valid_size_packets_through_the_validator(seed: int, n: int) -> None:
    """Packets whose every field is drawn at random, from garbage to sensor-shaped with any header bytes:
    the validator accepts exactly those a sensor could send, and both backends agree packet by packet."""
    rng = np.random.default_rng(seed)
    azimuth = np.where(rng.random((n, 12)) < 0.9, rng.integers(0, 36001, (n, 12)), rng.integers(0, 65536, (n, 12)))
    modes = np.where(rng.random(n) < 0.5, rng.choice(VALID_RETURN_MODES, n), rng.integers(0, 256, n))
    products = np.where(rng.random(n) < 0.5, rng.choice(VALID_PRODUCT_IDS, n), rng.integers(0, 256, n))
    raw = build_packets(azimuth, rng.integers(0, 65536, (n, 12, 32)), rng.integers(0, 256, (n, 12, 32)),
                        rng.integers(0, 2**32, n), modes, products)
    garbage = rng.random(n) < 0.2
    raw[garbage] = rng.integers(0, 256, (int(garbage.sum()), 1206), dtype=np.uint8)
    fields = PacketFields(raw)
    expected = ((fields.flags == 0xEEFF).all(axis=1) & (fields.azimuth <= 36000).all(axis=1)
                & np.isin(fields.return_mode, VALID_RETURN_MODES) & np.isin(fields.product_id, VALID_PRODUCT_IDS))
    ok, problems = check_packets(fields)
    np.testing.assert_array_equal(ok, expected)
    assert not ok[garbage].any()  # random bytes never pass (odds below 2^-192)
    _points, decode_problems = _decode_both(raw)
    assert decode_problems == problems


def _pcap(records: list[tuple[int, bytes]]) -> bytes:
    out = bytearray(struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1))
    for us, frame in records:
        out += struct.pack("<IIII", us // 10**6, us % 10**6, len(frame), len(frame)) + frame
    return bytes(out)


@pytest.fixture(scope="module")
def capture(shared_data: Path) -> bytes:
    """The first 200 records of the real VLP-16 capture."""
    with open(shared_data / "velodyne/vlp-16-test-90deg-1-50-frames.pcap", "rb") as f:
        records = [(round(ts * 1e6), buf) for _, (ts, buf) in zip(range(200), dpkt.pcap.Reader(f))]
    return _pcap(records)


def _read(path: Path) -> tuple[list[bytes], ImportReport]:
    report = ImportReport(str(path), "")
    try:
        got = [bytes(p) for _, p, _ in velodyne_packets(path, report)]
    except CaptureError:
        return [], report
    return got, report


@FILES
@given(st.sampled_from([b"\xd4\xc3\xb2\xa1", b"\x4d\x3c\xb2\xa1", b"\x0a\x0d\x0d\x0a"]), st.binary(max_size=4000))
def test_random_bytes_through_the_capture_readers(tmp_path: Path, magic: bytes, body: bytes) -> None:
    path = tmp_path / "random.cap"
    path.write_bytes(magic + body)
    report = ImportReport(str(path), "")
    try:
        packets = list(iter_udp(path, report))
    except CaptureError as err:
        assert str(path) in str(err) and "\n" not in str(err)
        return
    assert all(len(p.payload) < 65536 for p in packets)
    assert all(0 <= a < b <= len(magic) + len(body) for a, b in report.corrupt)
    assert all("\n" not in line for line in report.problems)


@FILES
@given(st.lists(st.tuples(st.integers(24, 10**6), st.integers(1, 255)), min_size=1, max_size=8),
       st.booleans())
def test_damaged_captures_keep_everything_before_the_damage(tmp_path: Path, capture: bytes, flips, as_pcapng: bool
                                                            ) -> None:
    """Bytes flipped anywhere in a real capture: no exception, and every packet of the records that end
    before the first flipped byte comes back unchanged, first."""
    blob = bytearray(capture)
    if as_pcapng:
        src = tmp_path / "src.pcap"
        src.write_bytes(capture)
        with open(src, "rb") as f, open(tmp_path / "ng.pcapng", "wb") as g:
            w = dpkt.pcapng.Writer(g)
            for ts, buf in dpkt.pcap.Reader(f):
                w.writepkt(buf, ts=ts)
        blob = bytearray((tmp_path / "ng.pcapng").read_bytes())
    clean = tmp_path / "clean.cap"
    clean.write_bytes(bytes(blob))
    full, _ = _read(clean)
    first = min(offset % len(blob) for offset, _ in flips)
    for offset, value in flips:
        blob[offset % len(blob)] ^= value
    path = tmp_path / "damaged.cap"
    path.write_bytes(bytes(blob))
    got, report = _read(path)
    prefix = tmp_path / "prefix.cap"
    prefix.write_bytes(bytes(blob[:first]))
    before, _ = _read(prefix)  # the records wholly before the first flip, read as a cut file
    if first >= 64:
        assert got[: len(before)] == before == full[: len(before)]
    assert len(got) <= len(full) + len(flips)


@pytest.fixture(scope="module")
def small_recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, list]:
    raw, stamps = synthetic_puck(0.4)
    path = tmp_path_factory.mktemp("rec") / "small.mcap"
    with RecordingWriter(path, chunk_size=16 * 1024) as w:
        for i in range(0, len(raw), 30):
            w.write_velodyne_scan(raw[i:i + 30], (stamps[i:i + 30] * 1e9).astype(np.int64))
    with RecordingReader(path) as r:
        messages = [(m.log_time_ns, bytes(m.data)) for m in r.messages()]
    return path.read_bytes(), messages


@FILES
@given(st.lists(st.tuples(st.integers(0, 10**7), st.integers(1, 255)), min_size=1, max_size=6),
       st.integers(0, 10**7), st.booleans())
def test_damaged_recordings_never_crash_the_reader(tmp_path: Path, small_recording, flips, cut: int,
                                                   salvage: bool) -> None:
    """Flipped bytes and a cut anywhere: the reader raises nothing but its one-line RecordingError, every
    message it yields is one that was written, and damage is reported."""
    blob, written = small_recording
    data = bytearray(blob[: max(8, cut % (len(blob) + 1))] if cut % 3 == 0 else blob)
    for offset, value in flips:
        data[offset % len(data)] ^= value
    path = tmp_path / "damaged.mcap"
    path.write_bytes(bytes(data))
    try:
        with RecordingReader(path, salvage_suspect=salvage) as r:
            got = [(m.log_time_ns, bytes(m.data)) for m in r.messages()]
            summary = r.summary(from_index=False)
            problems = r.problems
    except RecordingError as err:
        assert "\n" not in str(err)
        return
    assert sum(t.message_count for t in summary.topics.values()) == len(got)
    if not salvage:
        assert set(got) <= set(written)  # a skipped chunk never lets altered bytes through
    if len(got) < len(written) or data != bytearray(blob):
        assert problems or got == written or data[:8] != blob[:8]


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 0.9), st.integers(1, 6),
       st.lists(st.integers(1, 400), min_size=1, max_size=12))
def test_the_loss_rule_counts_known_drops_however_batched(seed: int, drop_rate: float, burst_len: int,
                                                          batches: list[int]) -> None:
    """Packets dropped at random from a real-rate stream (up to ~90 %, alone or in bursts) are counted
    exactly, and the count does not depend on how the stream is cut into batches (the recorder's 0.1 s
    slices against `info`'s whole file)."""
    rng = np.random.default_rng(seed)
    raw, _ = synthetic_puck(3.0)
    burst = rng.random(len(raw)) < drop_rate / burst_len
    drop = np.convolve(burst, np.ones(burst_len, bool))[: len(raw)] > 0
    drop[0] = drop[-1] = False
    kept = raw[~drop]
    az, us, modes, _ = header_fields(kept)
    whole = LossCounter()
    whole.add(us, az, modes)
    assert whole.finish() == int(drop.sum())
    sliced, start = LossCounter(), 0
    for size in batches * (len(kept) // sum(batches) + 1):
        sliced.add(us[start:start + size], az[start:start + size], modes[start:start + size])
        start += size
        if start >= len(kept):
            break
    assert sliced.finish() == whole.lost


@pytest.mark.parametrize("kept", [0.5, 0.2, 0.05])
def test_the_loss_rule_holds_through_a_flood(kept: float) -> None:
    """When a flood lets only 5 % of the real packets through, each step is still read against the true
    interval (a median would take two or twenty of them for one)."""
    raw, _ = synthetic_puck(12.0)
    keep = np.random.default_rng(int(kept * 100)).random(len(raw)) < kept
    keep[0] = keep[-1] = True
    az, us, modes, _ = header_fields(raw[keep])
    loss = LossCounter()
    loss.add(us, az, modes)
    assert loss.finish() == int((~keep).sum())
    assert abs(loss.nominal[False][0] - 1327.104) < 0.05
