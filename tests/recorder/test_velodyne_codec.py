"""Encoder round trips, corrupt input, streaming scan assembly and position packets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from recorder.imports.pcap import read_capture
from recorder.velodyne import (
    LAST,
    MODELS,
    RETURN_DUAL,
    RETURN_LAST,
    RETURN_STRONGEST,
    STRONGEST,
    assemble_scans,
    build_packets,
    decode_packets,
    decode_position_packets,
    encode_points,
    encode_ranges,
    get_model,
    pack_dual_returns,
    stack_payloads,
    view_packets,
)
from recorder.velodyne.decode import DEFAULT_MAX_RANGE, DEFAULT_MIN_RANGE

MODES = [RETURN_STRONGEST, RETURN_LAST, RETURN_DUAL]


@st.composite
def valid_packets(draw):
    """Random packets a sensor could send: flags right, pair blocks of dual mode sharing an azimuth,
    ranges either absent or inside the decoder's range window, dual pairs filled by the manual's rule."""
    model = get_model(draw(st.sampled_from(sorted(MODELS))))
    mode = draw(st.sampled_from(MODES))
    n = draw(st.integers(1, 4))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    lo = int(np.ceil(DEFAULT_MIN_RANGE / model.distance_resolution_m))
    hi = min(0xFFFF, int(DEFAULT_MAX_RANGE / model.distance_resolution_m))
    distance = rng.integers(lo, hi + 1, (n, 12, 32))
    distance[rng.random(distance.shape) < 0.2] = 0
    reflectivity = rng.integers(0, 256, (n, 12, 32))
    azimuth = rng.integers(0, 36001, (n, 12))
    if mode == RETURN_DUAL:
        azimuth[:, 1::2] = azimuth[:, 0::2]
        single = rng.random((n, 6, 32)) < 0.5  # one return: both blocks hold it
        no_return = distance[:, 0::2] == 0
        distance[:, 1::2] = np.where(single | no_return, distance[:, 0::2], distance[:, 1::2])
        reflectivity[:, 1::2] = np.where(single | no_return, reflectivity[:, 0::2], reflectivity[:, 1::2])
        distance[:, 1::2][distance[:, 1::2] == 0] = distance[:, 0::2][distance[:, 1::2] == 0]
    reflectivity[distance == 0] = 0  # no return, no reflectivity
    timestamp = rng.integers(0, 3_600_000_000, n)
    return model, mode, azimuth, distance, reflectivity, timestamp


@settings(max_examples=60, deadline=None)
@given(valid_packets())
def test_points_encode_back_to_the_same_bytes(case) -> None:
    model, mode, azimuth, distance, reflectivity, timestamp = case
    raw = build_packets(azimuth, distance, reflectivity, timestamp, mode, model.product_id)
    points, problems = decode_packets(raw, model)
    assert problems.count == 0
    again = encode_points(points, model, azimuth, timestamp, mode)
    assert again.tobytes() == raw.tobytes()
    ranges = encode_ranges(model, azimuth, distance * model.distance_resolution_m, reflectivity, timestamp, mode)
    assert ranges.tobytes() == raw.tobytes()


def test_dual_returns_follow_the_manual() -> None:
    """Last in the even block, strongest in the odd one, second strongest when strongest is last."""
    model = get_model("VLP-16")
    shape = (1, 6, 32)
    last = (np.full(shape, 20.0), np.full(shape, 10, np.uint8))
    strongest = (np.full(shape, 8.0), np.full(shape, 200, np.uint8))
    second = (np.full(shape, 5.0), np.full(shape, 5, np.uint8))  # weaker than the strongest, as always
    strongest[0][0, 1], strongest[1][0, 1] = 20.0, 10  # pair 1: the strongest is the last one
    second[0][0, 2] = np.nan  # pair 2: no second return
    strongest[0][0, 2], strongest[1][0, 2] = 20.0, 10  # ... so only one return at all
    dist, refl = pack_dual_returns(last, strongest, second)
    raw = encode_ranges(model, np.repeat(np.arange(6) * 40, 2)[None], dist, refl, [0], RETURN_DUAL)
    points, _ = decode_packets(raw, model)
    by_block = {}
    for b in range(6):
        rows = (points.channel // 32 // 2 == b) & (points.channel % 32 == 0)
        by_block[b] = (np.round(points.distance[rows], 3).tolist(), points.return_type[rows].tolist())
    assert by_block[0] == ([20.0, 8.0], [LAST, STRONGEST])
    assert by_block[1] == ([20.0, 5.0], [LAST | STRONGEST, 4])
    assert by_block[2] == ([20.0], [LAST | STRONGEST])  # the duplicate pair gives one point


def test_corrupt_packets_are_counted_and_skipped(shared_data: Path) -> None:
    raw, stamps, _ = read_capture(shared_data / "velodyne" / "vlp-16-test-90deg-1-50-frames.pcap")
    model = get_model("VLP-16")
    clean, _ = decode_packets(raw, model, stamps)
    bad = raw.copy()
    bad[10, 100:102] = 0x00  # block 1 flag
    bad[20, 2:4] = np.frombuffer(np.uint16(40000).tobytes(), np.uint8)  # azimuth 400°
    payloads = [p.tobytes() for p in bad]
    payload_stamps = stamps.tolist()
    payloads.insert(30, b"\xff\xee" * 100)  # short packet
    payloads.insert(40, np.random.default_rng(1).integers(0, 256, 1206, dtype=np.uint8).tobytes())  # garbage
    payload_stamps[30:30] = [0.0]
    payload_stamps[40:40] = [payload_stamps[40]]
    stacked, kept, problems = stack_payloads(payloads)
    assert problems.short_or_long == [30]
    points, decode_problems = decode_packets(stacked, model, np.array(payload_stamps)[kept])
    problems.extend(decode_problems)
    assert decode_problems.bad_flag == [10, 39] and decode_problems.bad_azimuth == [20]  # indices after stacking
    message = problems.message("capture.pcap")
    assert message.startswith("capture.pcap: skipped 4 corrupt Velodyne packet(s)") and "packet 10" in message
    # every point of every good packet is still there, unchanged
    good = ~np.isin(clean.packet, [10, 20])
    assert len(points) == int(good.sum())
    np.testing.assert_array_equal(points.xyz, clean.xyz[good])


@settings(max_examples=15, deadline=None)
@given(st.integers(1, 400), st.sampled_from([None, 0.0, 123.45]))
def test_streaming_gives_the_same_scans_as_one_batch(batch: int, cut_angle: float | None) -> None:
    from recorder.velodyne import synthetic_puck

    raw, stamps = synthetic_puck(0.6)
    model = get_model("Puck Hi-Res")
    whole = list(assemble_scans(raw, stamps, model, cut_angle))
    from recorder.velodyne import ScanAssembler

    assembler = ScanAssembler(model, cut_angle)
    parts = []
    for start in range(0, len(raw), batch):
        parts += assembler.add(raw[start:start + batch], stamps[start:start + batch])
    parts += assembler.finish()
    assert [len(s) for s in parts] == [len(s) for s in whole]
    assert [s.packet_count for s in parts] == [s.packet_count for s in whole]
    assert sum(s.packet_count for s in whole) == len(raw)
    for a, b in zip(parts, whole):
        np.testing.assert_array_equal(a.xyz, b.xyz)
        assert a.stamp == b.stamp


def test_cut_angle_puts_whole_rotations_between_cuts() -> None:
    from recorder.velodyne import synthetic_puck

    raw, stamps = synthetic_puck(1.0)
    scans = list(assemble_scans(raw, stamps, get_model("Puck Hi-Res"), cut_angle=90.0))
    last_azimuth = view_packets(raw)["blocks"]["azimuth"][:, 11].astype(int)
    ends = np.cumsum([s.packet_count for s in scans])[:-1] - 1
    # each scan ends with the first packet whose last block passed 90°
    assert all(last_azimuth[e] >= 9000 > last_azimuth[e - 1] for e in ends)
    assert all(abs(s.packet_count - 75.4) <= 1 for s in scans[1:-1])  # 754 packets/s at 10 Hz


def test_gap_ends_a_scan() -> None:
    from recorder.velodyne import synthetic_puck

    raw, stamps = synthetic_puck(0.5)
    stamps = stamps.copy()
    stamps[100:] += 1.0  # a one-second outage
    scans = list(assemble_scans(raw, stamps, get_model("Puck Hi-Res")))
    ends = np.cumsum([s.packet_count for s in scans])
    assert 100 in ends


def test_position_packets_real(shared_data: Path) -> None:
    *_, monterey = read_capture(shared_data / "velodyne" / "monterey-first-100-packets.pcap")
    data = [np.frombuffer(d, np.uint8) for d, _ in monterey]
    fixes = decode_position_packets(np.stack(data))
    assert len(fixes) == 299
    fix = fixes[0]
    assert fix.valid and fix.nmea.startswith("$GPRMC,220632,A")
    assert fix.latitude == pytest.approx(37 + 7.8324 / 60) and fix.longitude == pytest.approx(-(121 + 39.2864 / 60))
    raw, _, vlp = read_capture(shared_data / "velodyne" / "vlp-16-test-90deg-1-50-frames.pcap")
    fixes = decode_position_packets(np.stack([np.frombuffer(d, np.uint8) for d, _ in vlp]))
    assert len(fixes) == 367 and not any(f.valid for f in fixes) and {f.pps for f in fixes} == {"absent"}
    # the position packets carry the same clock as the data packets
    assert abs(int(fixes[0].timestamp_us) - int(raw[0, 1200:1204].view("<u4")[0])) < 1_000_000


def test_model_names() -> None:
    assert get_model("vlp16").name == "VLP-16"
    assert get_model("Puck_Hi-Res").name == "Puck Hi-Res"
    assert get_model("hdl-32e").num_lasers == 32
    with pytest.raises(ValueError, match="known models"):
        get_model("HDL-64E")
    assert get_model("VLP-16").rings.tolist() == [0, 8, 1, 9, 2, 10, 3, 11, 4, 12, 5, 13, 6, 14, 7, 15]
    assert STRONGEST == 1
