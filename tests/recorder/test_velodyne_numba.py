"""The numba decoder and scan cutter against their numpy references: identical arrays, byte for byte."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from recorder.velodyne import (
    MODELS,
    RETURN_DUAL,
    RETURN_LAST,
    RETURN_STRONGEST,
    ScanAssembler,
    ScanCutter,
    assemble_scans,
    build_packets,
    decode_packets,
    get_model,
)
from recorder.velodyne import decode as decode_module
from recorder.velodyne.scans import ScanBuffers
from replay.source import open_lidar

pytest.importorskip("numba")

POINT_FIELDS = ("xyz", "intensity", "ring", "laser", "azimuth", "distance", "time", "return_type", "packet", "channel")
SCAN_FIELDS = ("xyz", "intensity", "ring", "laser", "azimuth", "time", "return_type")
CAPTURES = {"vlp16": ("vlp-16-test-90deg-1-50-frames.pcap", "VLP-16"),
            "hdl32e": ("monterey-first-100-packets.pcap", "HDL-32E")}


def assert_identical(a: np.ndarray, b: np.ndarray, what: str) -> None:
    """Same dtype, shape and bytes (a -0.0 against a 0.0, or one ulp, fails)."""
    assert a.dtype == b.dtype, f"{what}: dtype {a.dtype} != {b.dtype}"
    assert a.shape == b.shape, f"{what}: shape {a.shape} != {b.shape}"
    if a.tobytes() != b.tobytes():
        differ = np.flatnonzero((a.view(np.uint8) != b.view(np.uint8)).reshape(len(a), -1).any(axis=1))
        raise AssertionError(f"{what}: {len(differ)} rows differ, first {differ[:5].tolist()}: "
                             f"{a[differ[:3]].tolist()} != {b[differ[:3]].tolist()}")


def assert_same_points(fast, reference) -> None:
    for name in POINT_FIELDS:
        a, b = getattr(fast, name), getattr(reference, name)
        assert_identical(np.ascontiguousarray(a), np.ascontiguousarray(b), name)


def assert_same_scans(fast: list, reference: list) -> None:
    assert [(s.index, s.stamp, s.packet_count) for s in fast] == [(s.index, s.stamp, s.packet_count) for s in reference]
    for a, b in zip(fast, reference):
        for name in SCAN_FIELDS:
            assert_identical(np.ascontiguousarray(getattr(a, name)), np.ascontiguousarray(getattr(b, name)),
                             f"scan {a.index} {name}")


def _capture(shared_data: Path, case: str) -> tuple[np.ndarray, np.ndarray]:
    raw, stamps = zip(*open_lidar(shared_data / "velodyne" / CAPTURES[case][0]).batches())
    return np.concatenate(raw), np.concatenate(stamps)


def test_numba_is_the_default_and_numpy_selectable(monkeypatch) -> None:
    assert decode_module.DEFAULT_BACKEND == "numba"
    assert ScanAssembler(get_model("VLP-16")).backend == "numba"
    monkeypatch.setattr(decode_module, "DEFAULT_BACKEND", "numpy")
    assert ScanAssembler(get_model("VLP-16")).backend == "numpy"
    with pytest.raises(ValueError, match="backend must be one of"):
        decode_packets(np.zeros((1, 1206), np.uint8), get_model("VLP-16"), backend="cuda")


def test_a_broken_numba_falls_back_to_numpy(monkeypatch) -> None:
    monkeypatch.setattr(decode_module, "DEFAULT_BACKEND", "numba")
    monkeypatch.setattr(decode_module, "_KERNELS", None)
    monkeypatch.setattr(decode_module, "_NUMBA_ERROR", "Numba needs NumPy 2.3 or less")
    with pytest.raises(ValueError, match="NumPy 2.3"):
        decode_module.resolve_backend("numba")
    with pytest.warns(RuntimeWarning, match="decoding with numpy"):
        assert ScanAssembler(get_model("VLP-16")).backend == "numpy"
    assert decode_module.resolve_backend(None) == "numpy"


@pytest.mark.parametrize("case", CAPTURES)
@pytest.mark.parametrize("time_source", ["host", "sensor"])
def test_real_captures_decode_identically(shared_data: Path, case: str, time_source: str) -> None:
    raw, stamps = _capture(shared_data, case)
    model = get_model(CAPTURES[case][1])
    fast, fast_problems = decode_packets(raw, model, stamps, time_source=time_source, backend="numba")
    reference, problems = decode_packets(raw, model, stamps, time_source=time_source, backend="numpy")
    assert len(reference) > 500_000
    assert_same_points(fast, reference)
    assert fast_problems == problems


@pytest.mark.parametrize("case", CAPTURES)
@pytest.mark.parametrize("cut_angle", [None, 90.0])
@pytest.mark.parametrize("time_source", ["host", "sensor"])
def test_real_captures_give_identical_scans(shared_data: Path, case: str, cut_angle, time_source: str) -> None:
    raw, stamps = _capture(shared_data, case)
    model = get_model(CAPTURES[case][1])
    fast = list(assemble_scans(raw, stamps, model, cut_angle, time_source=time_source, backend="numba"))
    reference = list(assemble_scans(raw, stamps, model, cut_angle, time_source=time_source, backend="numpy"))
    assert len(reference) > 10
    assert_same_scans(fast, reference)


@pytest.mark.parametrize("packets", ["none", "all corrupt"])
def test_nothing_to_decode_gives_the_same_empty_arrays(packets: str) -> None:
    model = get_model("VLP-16")
    raw = np.zeros((0 if packets == "none" else 3, 1206), np.uint8)
    stamps = np.arange(len(raw), dtype=np.float64)
    fast, fast_problems = decode_packets(raw, model, stamps, backend="numba")
    reference, problems = decode_packets(raw, model, stamps, backend="numpy")
    assert len(fast) == 0
    assert_same_points(fast, reference)
    assert fast_problems == problems and problems.count == len(raw)
    scans = {b: list(assemble_scans(raw, stamps, model, backend=b)) for b in ("numba", "numpy")}
    assert_same_scans(scans["numba"], scans["numpy"])


@st.composite
def packet_batches(draw):
    """Packets of any model, with per-laser tables built in or from a calibration (rotational and
    horizontal offsets), any return mode or a mix, dual pairs of one or two returns, ranges inside and
    outside the window, azimuth wraps, and corrupt packets (bad flags, azimuths above 360°)."""
    model = get_model(draw(st.sampled_from(sorted(MODELS))))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if draw(st.booleans()):
        k = model.num_lasers
        model = model.with_tables(model.vert_angles_deg + rng.normal(0, 0.2, k), rng.normal(0, 3, k),
                                  rng.normal(0, 0.01, k), rng.normal(0, 0.03, k))
    n = draw(st.integers(1, 30))
    mode = draw(st.sampled_from([RETURN_STRONGEST, RETURN_LAST, RETURN_DUAL, "mixed"]))
    modes = (rng.choice([RETURN_STRONGEST, RETURN_LAST, RETURN_DUAL, 0x00], n) if mode == "mixed"
             else np.full(n, mode))
    distance = np.where(rng.random((n, 12, 32)) < 0.8, rng.integers(0, 2000, (n, 12, 32)),
                        rng.integers(0, 0x10000, (n, 12, 32)))
    distance[rng.random(distance.shape) < 0.1] = 0
    reflectivity = rng.integers(0, 256, (n, 12, 32))
    start = rng.integers(0, 36001, n)
    azimuth = (start[:, None] + np.arange(12) * rng.integers(0, 3000, n)[:, None]) % 36001
    dual = modes == RETURN_DUAL
    azimuth[dual, 1::2] = azimuth[dual, 0::2]
    one_return = rng.random((n, 6, 32)) < 0.4
    same_distance = rng.random((n, 6, 32)) < 0.1  # same range, other reflectivity: two returns
    for pair in (one_return, same_distance):
        pair &= dual[:, None, None]
    distance[:, 1::2] = np.where(one_return | same_distance, distance[:, 0::2], distance[:, 1::2])
    reflectivity[:, 1::2] = np.where(one_return, reflectivity[:, 0::2], reflectivity[:, 1::2])
    raw = build_packets(azimuth, distance, reflectivity, rng.integers(0, 3_600_000_000, n), modes,
                        model.product_id)
    for p in np.flatnonzero(rng.random(n) < 0.1):
        raw[p, 100 * rng.integers(12):][:2] = rng.integers(0, 256, 2)  # a block flag (rarely still right)
    for p in np.flatnonzero(rng.random(n) < 0.1):
        azimuth_bytes = np.frombuffer(np.uint16(rng.integers(36001, 65536)).tobytes(), np.uint8)
        raw[p, 100 * rng.integers(12) + 2:][:2] = azimuth_bytes
    stamps = 1.7e9 + np.cumsum(rng.exponential(0.02, n))
    stamps = None if draw(st.integers(0, 4)) == 0 else stamps
    kwargs = dict(time_source=draw(st.sampled_from(["host", "sensor"])),
                  min_range=draw(st.sampled_from([0.1, 0.0, 1.5])), max_range=draw(st.sampled_from([200.0, 3.0, 1e4])))
    return model, raw, stamps, kwargs


@settings(max_examples=300, deadline=None)
@given(packet_batches())
def test_generated_packets_decode_identically(case) -> None:
    model, raw, stamps, kwargs = case
    fast, fast_problems = decode_packets(raw, model, stamps, backend="numba", **kwargs)
    reference, problems = decode_packets(raw, model, stamps, backend="numpy", **kwargs)
    assert_same_points(fast, reference)
    assert fast_problems == problems


@settings(max_examples=100, deadline=None)
@given(packet_batches(), st.sampled_from([None, 0.0, 359.99, 180.0]), st.integers(1, 12))
def test_generated_packets_give_identical_scans(case, cut_angle, batch: int) -> None:
    model, raw, stamps, kwargs = case
    stamps = np.arange(len(raw)) * 0.05 + 1.7e9 if stamps is None else stamps  # scans need host stamps
    runs = {}
    for backend in ("numba", "numpy"):
        assembler = ScanAssembler(model, cut_angle, max_duration=0.2, backend=backend, **kwargs)
        scans = []
        for i in range(0, len(raw), batch):
            scans += assembler.add(raw[i:i + batch], stamps[i:i + batch])
        runs[backend] = (scans + assembler.finish(), assembler.problems)
    assert_same_scans(runs["numba"][0], runs["numpy"][0])
    assert runs["numba"][1] == runs["numpy"][1]
    assert sum(s.packet_count for s in runs["numba"][0]) == len(raw)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([None, 0.0, 90.0, 359.99]), st.lists(st.integers(1, 300), min_size=1))
def test_cutter_kernel_follows_push(seed: int, cut_angle, batches: list[int]) -> None:
    """The same cuts and state, batch after batch, through turns, gaps, stalls and corrupt azimuths."""
    rng = np.random.default_rng(seed)
    n = sum(batches)
    turn = np.cumsum(rng.choice([0, 50, 200, 400, 9000], n, p=[0.05, 0.4, 0.4, 0.1, 0.05]))
    azimuth = np.tile((turn % 36000)[:, None], (1, 12))
    azimuth[rng.random(n) < 0.03, rng.integers(12)] = 40000
    azimuth[rng.integers(n), rng.integers(12)] = 40000
    azimuth[rng.random(n) < 0.01, 11] = 36000
    raw = build_packets(azimuth, np.zeros((n, 12, 32)), np.zeros((n, 12, 32)), np.zeros(n), RETURN_STRONGEST, 0x22)
    stamps = np.cumsum(np.where(rng.random(n) < 0.02, 0.5, 0.0013))
    fast, reference = ScanCutter(cut_angle, backend="numba"), ScanCutter(cut_angle, backend="numpy")
    start = 0
    for size in batches:
        part, part_stamps = raw[start:start + size], stamps[start:start + size]
        assert fast.cut_batch(part, part_stamps) == reference.cut_batch(part, part_stamps)
        assert vars(fast) | {"backend": ""} == vars(reference) | {"backend": ""}
        start += size


def test_recycled_buffers_never_overwrite_a_live_scan(shared_data: Path) -> None:
    """Scans whose arrays (or any view of them) are still held keep their memory; dropped ones' memory
    is reused."""
    raw, stamps = _capture(shared_data, "vlp16")
    model = get_model("VLP-16")
    reference = list(assemble_scans(raw, stamps, model, backend="numpy"))
    held, bases = {}, set()
    for scan in assemble_scans(raw, stamps, model, backend="numba"):
        bases.add(id(scan.time.base))
        if scan.index % 3 == 0:
            held[scan.index] = ("time", scan.time)
        elif scan.index % 3 == 1:
            held[scan.index] = ("xyz", scan.xyz[:, 1][::2])  # only a view of a view
    assert len(bases) <= len(held) + 1  # each dropped scan's memory went to the next scan
    for index, (name, array) in held.items():
        expected = getattr(reference[index], name)
        assert_identical(array, expected if name == "time" else expected[:, 1][::2], f"scan {index} {name}")


def test_scan_buffers_come_back_when_free() -> None:
    """A buffer is free once no view cut from its arrays (what a Scan holds) is alive."""
    pool = ScanBuffers(keep=2)
    first = pool.take(10)[5][:100]
    base = id(first.base)
    again = pool.take(10)[0][:, :100].T
    assert id(again.base) != base  # still referenced by `first`
    del first, again
    assert id(pool.take(10)[0].base) == base
    held = pool.take(10)[3][5:][::2]  # a view of a view
    assert id(pool.take(10)[3][5:].base) != base
    del held
    assert id(pool.take(100)[0].base) != base  # too small
