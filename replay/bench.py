"""`litmap bench`: throughput figures against DESIGN.md's targets, with an anchor measured in the same run."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recorder.velodyne import assemble_scans, encode_ranges, get_model

DECODE_TARGET_RATIO = 3.0


@dataclass
class BenchRow:
    name: str
    value: float
    unit: str
    target: str = ""
    ok: bool | None = None


def best_rate(fn: Callable[[], int], items: int, repeats: int, min_time: float = 0.3) -> tuple[float, int]:
    """Best items/s over `repeats` runs of at least `min_time` each (the least disturbed run)."""
    best, result = 0.0, 0
    for _ in range(repeats):
        count, start = 0, time.perf_counter()
        while True:
            result = fn()
            count += 1
            elapsed = time.perf_counter() - start
            if elapsed >= min_time:
                break
        best = max(best, items * count / elapsed)
    return best, result


def synthetic_puck(seconds: float = 2.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Puck Hi-Res packets of a 10 Hz spin in a room (ranges 1–30 m), for runs without real data."""
    model = get_model("Puck Hi-Res")
    rng = np.random.default_rng(seed)
    n = int(seconds * 754)
    offsets = model.firing_offsets_s(False)
    t_us = np.arange(n) * 1327.104
    block_t = t_us[:, None] + offsets[:, 0][None, :] * 1e6
    azimuth = np.rint(block_t * 1e-6 * 36000 * 10).astype(np.int64) % 36000
    distance = rng.uniform(1, 30, (n, 12, 32))
    distance[rng.random(distance.shape) < 0.03] = 0
    reflectivity = rng.integers(0, 255, distance.shape)
    raw = encode_ranges(model, azimuth, distance, reflectivity, t_us.astype(np.int64))
    return raw, 1.7e9 + t_us * 1e-6 + 0.0013


def _load_pcap(path: Path, model_byte: int | None) -> tuple[np.ndarray, np.ndarray]:
    from replay.source import open_lidar

    raw, stamps = zip(*open_lidar(path).batches())
    raw, stamps = np.concatenate(raw).copy(), np.concatenate(stamps)
    if model_byte is not None:
        raw[:, 1205] = model_byte
    return raw, stamps


def decode_inputs(shared_data: Path | None) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """(label, model, packets, stamps) for each benchmark input that is available."""
    inputs = []
    if shared_data is not None:
        velodyne = shared_data / "velodyne"
        vlp16 = velodyne / "vlp-16-test-90deg-1-50-frames.pcap"
        hdl32 = velodyne / "monterey-first-100-packets.pcap"
        if vlp16.exists():
            inputs.append(("VLP-16 real (1902 pkts)", "VLP-16", *_load_pcap(vlp16, 0x22)))
        if hdl32.exists():
            inputs.append(("HDL-32E real (2702 pkts)", "HDL-32E", *_load_pcap(hdl32, None)))
    inputs.append(("Puck Hi-Res synthetic (2 s)", "Puck Hi-Res", *synthetic_puck()))
    return inputs


def bench_decode(shared_data: Path | None, repeats: int = 5) -> list[BenchRow]:
    """Our scan assembly vs velodyne-decoder's StreamDecoder on the same packets, same process."""
    import velodyne_decoder as vd

    vd_models = {"VLP-16": vd.Model.VLP16, "HDL-32E": vd.Model.HDL32E, "Puck Hi-Res": vd.Model.PuckHiRes}
    rows = []
    for label, model_name, raw, stamps in decode_inputs(shared_data):
        rows += _decode_rows(label, model_name, raw, stamps, vd_models[model_name], repeats)
    return rows


def _decode_rows(label: str, model_name: str, raw: np.ndarray, stamps: np.ndarray, vd_model, repeats: int):
    import velodyne_decoder as vd

    model = get_model(model_name)
    payloads = [bytes(p) for p in raw]
    stamp_list = stamps.tolist()

    def ours() -> int:
        return sum(len(s) for s in assemble_scans(raw, stamps, model))

    def anchor() -> int:
        decoder = vd.StreamDecoder(vd.Config(model=vd_model))
        n = 0
        for t, p in zip(stamp_list, payloads):
            result = decoder.decode(t, p)
            if result is not None:
                n += len(result[1])
        result = decoder.finish()
        return n + (len(result[1]) if result is not None else 0)

    # interleave the two so both see the same machine load
    rate_vd = rate_ours = 0.0
    for _ in range(repeats):
        r, points_vd = best_rate(anchor, len(raw), 1)
        rate_vd = max(rate_vd, r)
        r, points_ours = best_rate(ours, len(raw), 1)
        rate_ours = max(rate_ours, r)
    same = points_vd == points_ours
    ratio = rate_ours / rate_vd
    return [
        BenchRow(f"{label}: velodyne-decoder StreamDecoder", rate_vd, "packets/s"),
        BenchRow(f"{label}: litmap scans", rate_ours, "packets/s"),
        BenchRow(f"{label}: ratio", ratio, "x", f">= {DECODE_TARGET_RATIO:g}x", ratio >= DECODE_TARGET_RATIO),
        BenchRow(f"{label}: same point count", float(same), "bool", "1", same),
    ]


def format_rows(title: str, rows: list[BenchRow]) -> str:
    width = max(len(r.name) for r in rows)
    lines = [title, f"{'measure':<{width}}  {'value':>14}  {'unit':<10} {'target':<10} ok"]
    for r in rows:
        ok = "" if r.ok is None else ("yes" if r.ok else "NO")
        value = f"{r.value:,.0f}" if r.value >= 100 else f"{r.value:.2f}"
        lines.append(f"{r.name:<{width}}  {value:>14}  {r.unit:<10} {r.target:<10} {ok}")
    return "\n".join(lines)


BENCHES: dict[str, Callable[..., list[BenchRow]]] = {"decode": bench_decode}
