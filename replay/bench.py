"""`litmap bench`: throughput figures against DESIGN.md's targets, with an anchor measured in the same run."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fusion.parallel import available_cores
from recorder.recording import RecordingReader
from recorder.velodyne import assemble_scans, get_model, synthetic_puck
from recorder.velodyne.decode import numba_error, resolve_backend

from .cpu_use import CpuSampler, CpuUse

DECODE_TARGET_RATIO = 3.0
# The public recordings next to a checkout (`../shared/data`): the benchmarks' real inputs and the tests'.
SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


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
    """Our scan assembly (numba and numpy backends) vs velodyne-decoder's StreamDecoder on the same
    packets in the same process, the numba kernels' start-up cost, and what the live view (which
    decodes one rotation a second) costs per second of recording."""
    import velodyne_decoder as vd

    vd_models = {"VLP-16": vd.Model.VLP16, "HDL-32E": vd.Model.HDL32E, "Puck Hi-Res": vd.Model.PuckHiRes}
    rows = []
    for label, model_name, raw, stamps in decode_inputs(shared_data):
        rows += _decode_rows(label, model_name, raw, stamps, vd_models[model_name], repeats)
    if numba_error() is None:
        rows += jit_rows()
    rows += live_view_rows(repeats)
    return rows


LIVE_RATE = 3016.0  # packets/s: twice the VLP-16's dual-return rate, the recorder benchmark's load
LIVE_CAMERAS = 4


def _second_of_frames(rate: float, cameras: int) -> list[tuple[int, dict, bytes]]:
    """The frames the recorder sends the live view in one second at `rate` packets/s with `cameras`
    1280×720 test-pattern cameras: one packet window, a thumbnail per camera, plots and diagnostics."""
    from calib.rig import CameraConfig
    from recorder.liveview import protocol as p
    from recorder.record.cameras import PatternCamera

    n = int(p.SCAN_WINDOW_S * rate)
    raw, _ = synthetic_puck(n / 754.0 + 0.01)
    raw = raw[:n]
    t0 = time.time_ns()
    stamps = t0 + (np.arange(n) * 1e9 / rate).astype(np.int64)
    names = [f"cam{i}" for i in range(cameras)]
    frames = [(p.PACKETS, {"n": n}, stamps.astype("<i8").tobytes() + raw.tobytes())]
    for name in names:
        jpeg, stamp = PatternCamera(CameraConfig(name, f"testpattern:{name}", 1280, 720, 30.0), {}).read()
        frames.append((p.IMAGE, {"camera": name, "stamp_ns": stamp}, jpeg))
    frames.append((p.STATS, {p.STATS_TIME: t0 * 1e-9, p.PLOT_PACKETS: rate, p.PLOT_LOST: 0,
                             p.PLOT_FPS: dict.fromkeys(names, 30.0), p.PLOT_DROPPED: dict.fromkeys(names, 0),
                             p.PLOT_DISK_FREE: 50.0, p.PLOT_WRITE: 7.4}, b""))
    status = [["litmap record: lidar", 0, "ok"], ["litmap record: position", 0, "ok"],
              *([f"litmap record: camera {c}", 0, "recording"] for c in names), ["litmap record: writer", 0, "ok"]]
    frames.append((p.DIAGNOSTICS, {"stamp_ns": t0, "status": status}, b""))
    return frames


def live_view_rows(repeats: int = 5, rate: float = LIVE_RATE, cameras: int = LIVE_CAMERAS) -> list[BenchRow]:
    """The live view's CPU per second of recording: the view process decoding the rotation it shows and
    logging it, the thumbnails, plots and log (encoded, then thrown away: serving them is Rerun's server's work, in
    `tests/bench/bench_recorder.py --live-view`), and the recorder's side (the feed, 3 s in real time)."""
    import rerun as rr

    from recorder.liveview.view import LiveView, warm_up

    frames = _second_of_frames(rate, cameras)
    stream = rr.RecordingStream("litmap_live_bench")
    stream.save(os.devnull)  # encoded as for the server, then thrown away
    view = LiveView(stream, "Puck Hi-Res", [f"cam{i}" for i in range(cameras)])
    warm_up()
    best = float("inf")
    for _ in range(repeats):
        start = time.process_time()
        for frame in frames:
            view.handle(*frame)
        stream.flush()
        best = min(best, time.process_time() - start)
    stream.disconnect()
    feed = feed_cost(rate, cameras)
    label = f"{rate:.0f} packets/s, {cameras} × 1280×720 cameras"
    return [BenchRow(f"live view process: CPU per second of recording ({label})", best * 1000, "ms/s"),
            BenchRow(f"live view feed in the recorder: CPU per second of recording ({label})", feed * 1000, "ms/s")]


def feed_cost(rate: float, cameras: int, seconds: float = 3.0) -> float:
    """CPU seconds per second of the recorder's side of the view: the writer's slices, every camera frame
    and the plots offered to the feed in real time, and its sender thread writing them to a pipe that a
    process other than this one reads (each thread's own CPU time)."""
    import sys
    import threading

    from recorder.liveview.feed import LiveFeed, LiveViewOptions
    from recorder.liveview.protocol import READY, STATS
    from recorder.record.writer import SCAN_SLICE_NS
    from recorder.recording import DiagnosticStatus

    names = [f"cam{i}" for i in range(cameras)]
    per_slice = int(rate * SCAN_SLICE_NS * 1e-9)
    raw, _ = synthetic_puck(per_slice / 754.0 + 0.01)
    raw = raw[:per_slice]
    jpeg = bytes(90_000)
    feed = LiveFeed(LiveViewOptions(), "Puck Hi-Res", names)
    feed.start([sys.executable, "-c", f"import sys; print({READY!r}, flush=True); "
                "[None for _ in iter(lambda: sys.stdin.buffer.read(1 << 20), b'')]"])
    while feed.state == "starting":
        time.sleep(0.01)
    plots = next(meta for kind, meta, _ in _second_of_frames(rate, cameras) if kind == STATS)
    statuses = [DiagnosticStatus(f"litmap record: camera {name}", 0, "recording", name) for name in names]
    sender = next(t for t in threading.enumerate() if t.name == "live-view-sender")
    sender_clock = time.pthread_getcpuclockid(sender.ident)  # the sender thread's own CPU time
    sender0, calls, t0 = time.clock_gettime(sender_clock), 0.0, time.monotonic()
    frame, slice_ns, second = 0, 0, 0
    while (elapsed := time.monotonic() - t0) < seconds:
        stamps = time.time_ns() + (np.arange(per_slice) * 1e9 / rate).astype(np.int64)
        c0 = time.thread_time()  # the calls the capture threads make, not this loop's own work
        if elapsed >= second:  # the status loop's plots and diagnostics
            feed.stats(plots)
            feed.diagnostics(time.time_ns(), statuses)
            second += 1
        while frame < elapsed * 30:  # each camera's frames, as the camera threads hand them over
            for name in names:
                feed.image(name, jpeg, time.time_ns())
            frame += 1
        while slice_ns < elapsed * 1e9:  # the writer's 0.1 s slices
            feed.lidar(raw, stamps)
            slice_ns += SCAN_SLICE_NS
        calls += time.thread_time() - c0
        time.sleep(0.01)
    cpu = calls + time.clock_gettime(sender_clock) - sender0
    feed.close()
    return cpu / seconds


def _decode_rows(label: str, model_name: str, raw: np.ndarray, stamps: np.ndarray, vd_model, repeats: int):
    import velodyne_decoder as vd

    model = get_model(model_name)
    payloads = [bytes(p) for p in raw]
    stamp_list = stamps.tolist()

    def ours(backend: str) -> Callable[[], int]:
        return lambda: sum(len(s) for s in assemble_scans(raw, stamps, model, backend=backend))

    def anchor() -> int:
        decoder = vd.StreamDecoder(vd.Config(model=vd_model))
        n = 0
        for t, p in zip(stamp_list, payloads):
            result = decoder.decode(t, p)
            if result is not None:
                n += len(result[1])
        result = decoder.finish()
        return n + (len(result[1]) if result is not None else 0)

    runs = {"velodyne-decoder": anchor, "numpy": ours("numpy")}
    if numba_error() is None:
        runs["numba"] = ours("numba")
        runs["numba"]()  # the first call loads (or compiles) the kernels: not part of the throughput
    rates = dict.fromkeys(runs, 0.0)
    points = {}
    for _ in range(repeats):  # interleaved, so that all see the same machine load
        for name, fn in runs.items():
            rate, points[name] = best_rate(fn, len(raw), 1)
            rates[name] = max(rates[name], rate)
    rows = [BenchRow(f"{label}: {_RUN_TITLES[name]}", rates[name], "packets/s") for name in runs]
    for name in ("numba", "numpy"):
        if name in rates:
            ratio = rates[name] / rates["velodyne-decoder"]
            ok = ratio >= DECODE_TARGET_RATIO if name == resolve_backend(None) else None
            rows.append(BenchRow(f"{label}: {name} / velodyne-decoder", ratio, "x", f">= {DECODE_TARGET_RATIO:g}x", ok))
    same = len(set(points.values())) == 1
    rows.append(BenchRow(f"{label}: same point count ({', '.join(runs)})", float(same), "bool", "1", same))
    return rows


_RUN_TITLES = {"velodyne-decoder": "velodyne-decoder StreamDecoder", "numpy": "litmap scans, numpy",
               "numba": "litmap scans, numba"}

# Run in a fresh interpreter: import the kernels, then time the first decode and scan assembly (which
# load the compiled kernels from numba's cache, or compile and cache them when the cache is empty).
_JIT_PROBE = """
import json, sys, time
import numpy as np
from recorder.velodyne import assemble_scans, decode_packets, encode_ranges, get_model
from recorder.velodyne.decode import load_kernels
t0 = time.perf_counter()
load_kernels()
t1 = time.perf_counter()
model = get_model("VLP-16")
raw = encode_ranges(model, np.zeros((200, 12)), np.full((200, 12, 32), 5.0), np.ones((200, 12, 32)), np.zeros(200))
stamps = np.arange(200) * 1e-3
decode_packets(raw, model, stamps, backend="numba")
list(assemble_scans(raw, stamps, model, backend="numba"))
t2 = time.perf_counter()
print(json.dumps({"import": t1 - t0, "first_call": t2 - t1}))
"""


def jit_probe(cache_dir: Path) -> dict[str, float]:
    """Start-up of the numba kernels in a new process whose numba cache is `cache_dir`."""
    import json
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir),
               PYTHONPATH=os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, "-c", _JIT_PROBE], env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def jit_rows() -> list[BenchRow]:
    """The numba kernels' first-call cost, cold (empty cache: compiled) and cached (loaded)."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="litmap-numba-cache-") as tmp:
        cold = jit_probe(Path(tmp))
        cached = jit_probe(Path(tmp))
    return [
        BenchRow("numba: import numba + kernels module", cached["import"] * 1000, "ms"),
        BenchRow("numba: first call, cold (empty cache, compiles)", cold["first_call"] * 1000, "ms"),
        BenchRow("numba: first call, cached", cached["first_call"] * 1000, "ms"),
    ]


def format_rows(title: str, rows: list[BenchRow]) -> str:
    width = max(len(r.name) for r in rows)
    lines = [title, f"{'measure':<{width}}  {'value':>14}  {'unit':<10} {'target':<10} ok"]
    for r in rows:
        ok = "" if r.ok is None else ("yes" if r.ok else "NO")
        value = f"{r.value:,.0f}" if r.value >= 100 else f"{r.value:.2f}"
        lines.append(f"{r.name:<{width}}  {value:>14}  {r.unit:<10} {r.target:<10} {ok}")
    return "\n".join(lines)


def bench_recording(shared_data: Path | None, repeats: int = 3) -> list[BenchRow]:
    """MCAP write and read of VelodyneScan messages, against 10× the fastest Velodyne packet rate."""
    import tempfile

    from recorder.recording import RecordingReader, RecordingWriter

    target = 10 * 3016
    rng = np.random.default_rng(4)
    base = rng.integers(0, 64, (150, 1206), dtype=np.uint8)  # low-entropy payloads like real returns
    n_msgs = 200
    stamps = 1_700_000_000_000_000_000 + np.arange(150 * n_msgs, dtype=np.int64) * 1_326_000
    write = read = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        for _ in range(repeats):
            start = time.perf_counter()
            with RecordingWriter(path) as w:
                for i in range(n_msgs):
                    w.write_velodyne_scan(base, stamps[i * 150:(i + 1) * 150])
            write = max(write, len(stamps) / (time.perf_counter() - start))
            start = time.perf_counter()
            with RecordingReader(path) as r:
                n = sum(len(s) for _, s, _ in r.velodyne_messages())
            read = max(read, n / (time.perf_counter() - start))
    return [BenchRow("MCAP write, VelodyneScan", write, "packets/s", f">= {target:,}", write >= target),
            BenchRow("MCAP read, VelodyneScan", read, "packets/s", f">= {target:,}", read >= target)]


def bench_live(shared_data: Path | None, repeats: int = 1) -> list[BenchRow]:
    """`litmap sim --live` over loopback: the packet rate a receiver sees against the sensor's own."""
    import socket
    import threading

    from recorder.sim.live import send_live

    nominal = 1.0 / (12 * 2 * 55.296e-6)  # Puck Hi-Res, strongest return
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.5)
    arrivals: list[float] = []
    done = threading.Event()

    def receive() -> None:
        while not done.is_set():
            try:
                sock.recv(2048)
            except TimeoutError:
                continue
            arrivals.append(time.perf_counter())

    thread = threading.Thread(target=receive, daemon=True)
    thread.start()
    send_live("127.0.0.1", sock.getsockname()[1], "eval", duration=2.0, seed=3)
    time.sleep(0.5)
    done.set()
    thread.join()
    sock.close()
    t = np.asarray(arrivals)
    rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 else 0.0
    per_50ms = np.histogram(t, bins=np.arange(t[0], t[-1], 0.05))[0] if len(t) > 1 else np.zeros(1)
    ok = abs(rate - nominal) <= 0.02 * nominal
    return [BenchRow("live UDP rate (Puck Hi-Res, 2 s)", rate, "packets/s", f"{nominal:.1f} ±2%", ok),
            BenchRow("live UDP packets per 50 ms, median", float(np.median(per_50ms)), "packets",
                     f"{0.05 * nominal:.1f}"),
            BenchRow("live UDP packets per 50 ms, worst", float(per_50ms.max()), "packets",
                     f"<= {2.5 * 0.05 * nominal:.0f}", bool(per_50ms.max() <= 2.5 * 0.05 * nominal))]


FUSION_TARGET_HZ = 200.0  # one ~30k-point rotation, four 1280×720 cameras, one core
FUSION_BIG_TARGET_HZ = 30.0  # a 300k-point frame (DESIGN.md names no core count for it: every core)


def _fusion_inputs(tmp: Path):
    """A simulated LIGHT rotation (~29k points) with its four frames, and a 300k-point frame made of ten
    rotations (the rings of each kept apart)."""
    from calib.types import Scan
    from recorder.sim import default_rig, simulate
    from replay.streams import RecordingStreams

    path = tmp / "fusion.mcap"
    simulate(path, "eval", lux=480.0, duration=1.2, seed=3)
    rig = default_rig(3).rig
    streams = RecordingStreams(path, rig=rig)
    rotations = [r for r in streams.rotations() if len(r.frames) == 4]
    scans = [r.scan for r in rotations[:10]]
    big = Scan(0, scans[-1].stamp, np.concatenate([s.xyz for s in scans]),
               np.concatenate([s.intensity for s in scans]),
               np.concatenate([s.ring.astype(np.uint16) + 16 * k for k, s in enumerate(scans)]).astype(np.uint16),
               np.concatenate([s.laser for s in scans]), np.concatenate([s.azimuth for s in scans]),
               np.concatenate([s.time for s in scans]), np.concatenate([s.return_type for s in scans]), 0)
    jpegs = {}
    with RecordingReader(path) as reader:
        for im in reader.images():
            jpegs.setdefault(im.camera, im.data)
    return rig, rotations[0], big, jpegs, streams.model


def bench_fusion(shared_data: Path | None, repeats: int = 5) -> list[BenchRow]:
    """Colouring rate: a rotation on one core, a 300k-point frame on every core the machine gives (and on
    one), each with and without the occlusion test, and plain Algorithm 1 (undistort each image, project,
    3×3 mean) in the same run; JPEG decoding apart."""
    import tempfile

    import cv2

    from fusion.algorithm1 import algorithm1, undistort_frame
    from fusion.colourise import colourise, options_for_scan
    from fusion.parallel import workers_for

    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as tmp:
        rig, rotation, big, jpegs, model = _fusion_inputs(Path(tmp))
    frames, scan = rotation.frames, rotation.scan
    options = options_for_scan(scan)
    no_occlusion = replace(options, occlusion=False)
    many = workers_for(len(big))
    undistorted = {n: undistort_frame(rig.camera(n), f.image_at(rig.camera(n).width, rig.camera(n).height))
                   for n, f in frames.items()}
    rows = []
    for label, points, target, workers in ((f"{len(scan):,}-point rotation", scan, FUSION_TARGET_HZ, 1),
                                           (f"{len(big):,}-point frame", big, FUSION_BIG_TARGET_HZ, many)):
        cores = f"{workers} core{'s' if workers > 1 else ''}"
        runs = {f"ours ({cores})": lambda s, w=workers: colourise(s, rig.cameras, frames, options=options, workers=w)}
        if workers > 1:
            runs["ours (1 core)"] = lambda s: colourise(s, rig.cameras, frames, options=options, workers=1)
        runs[f"ours, no occlusion test ({cores})"] = lambda s, w=workers: colourise(
            s, rig.cameras, frames, options=no_occlusion, workers=w)
        runs["Algorithm 1 (undistort + project + 3×3)"] = lambda s: algorithm1(s, rig.cameras, frames)
        runs["Algorithm 1, images undistorted beforehand"] = lambda s: algorithm1(s, rig.cameras, frames, undistorted)
        for fn in runs.values():  # compile / load the kernels, start the threads
            fn(points)
        rates = {name: best_rate(lambda fn=fn, p=points: fn(p), 1, repeats, 0.3)[0] for name, fn in runs.items()}
        ours = f"ours ({cores})"
        for name, rate in rates.items():
            ok = rate >= target if name == ours else None
            rows.append(BenchRow(f"{label}, 4 × 1280×720: {name}", rate, "Hz", f">= {target:g}" if ok is not None
                                 else "", ok))
        rows.append(BenchRow(f"{label}: ours / Algorithm 1", rates[ours] / rates[
            "Algorithm 1 (undistort + project + 3×3)"], "x"))
    from replay.streams import FRAME_DECODES

    for scale, flag in ((1.0, "full size"), (0.5, "half size, the replay's default")):
        decode = best_rate(lambda s=scale: [cv2.imdecode(np.frombuffer(j, np.uint8), FRAME_DECODES[s])
                                            for j in jpegs.values()], 1, repeats, 0.3)[0]
        rows.append(BenchRow(f"JPEG decoding of the four frames at {flag} (not in the rates above)", decode, "Hz"))
    return rows


REPLAY_TARGETS = {"LIGHT": 3.0, "DARK": 1.0}  # × real time on this 2-core machine (DESIGN.md)
REPLAY_SECONDS = 4.0
# the targets are judged on the recording looped to this length: a replay's start-up (~1.2 s here: rerun's
# import, the registration process, the compiled kernels' caches) is a third of a 4 s recording's time
REPLAY_THROUGHPUT_SECONDS = 20.0
MEMORY_MINUTES = 5.0


def loop_recording(src: Path, dst: Path, seconds: float) -> Path:
    """`src` played again and again for `seconds`: every stamp (log times, message headers, the packets'
    receive stamps and their own sensor clock) moved on by the loop's length, so that it reads as one long
    recording of a rig standing in the same place. For measuring memory over long replays."""
    import struct

    from recorder.recording import RecordingWriter
    from recorder.recording.schemas import VELODYNE_SCAN, decode_velodyne_scan, encode_velodyne_scan

    with RecordingReader(src) as reader:
        messages = [(m.topic, m.schema_name, m.log_time_ns, m.publish_time_ns, bytes(m.data))
                    for m in reader.messages()]
        metadata = reader.metadata()
    first, last = min(m[2] for m in messages), max(m[2] for m in messages)
    loop_ns = last - first + 100_000_000
    with RecordingWriter(dst) as writer:
        for name, data in metadata.items():
            writer.add_metadata(name, data)
        for k in range(max(1, int(np.ceil(seconds * 1e9 / loop_ns)))):
            shift = k * loop_ns
            for topic, schema, log_ns, pub_ns, data in messages:
                if schema == VELODYNE_SCAN:
                    packets, stamps, header, frame = decode_velodyne_scan(data)
                    packets = packets.copy()
                    sensor_us = packets[:, 1200:1204].copy().view("<u4")[:, 0].astype(np.int64)
                    packets[:, 1200:1204] = ((sensor_us + shift // 1000) % 3_600_000_000).astype("<u4") \
                        .view(np.uint8).reshape(-1, 4)
                    data = encode_velodyne_scan(packets, stamps + shift, header + shift, frame)
                elif k and len(data) >= 12 and data[:2] == b"\x00\x01":  # CDR: every message starts with a header
                    sec, nsec = struct.unpack_from("<iI", data, 4)
                    total = sec * 1_000_000_000 + nsec + shift
                    data = data[:4] + struct.pack("<iI", total // 1_000_000_000, total % 1_000_000_000) + data[12:]
                if k and topic.endswith("/camera_info"):
                    continue
                writer.write_raw(topic, schema, data, log_ns + shift, pub_ns + shift)
    return dst


# starts a command and prints its peak memory: a process begins with its parent's peak (fork, then exec keep
# it), so the replay is started from this small one, not from the bench
_PEAK_LAUNCHER = """import os, subprocess, sys
child = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL)
_pid, status, usage = os.wait4(child.pid, 0)
print(usage.ru_maxrss)
sys.exit(os.waitstatus_to_exitcode(status))
"""


def _peak_rss_mb(args: list[str]) -> tuple[float, float]:
    """Peak resident memory (MB) and wall time of `litmap ARGS` in a fresh process: that process's own and
    its children's (the registration), not the largest of every child the bench has had nor the bench's."""
    import subprocess
    import sys

    start = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", _PEAK_LAUNCHER, sys.executable, "-m", "replay.cli", *args],
                         check=True, capture_output=True, text=True)
    return int(out.stdout.split()[-1]) / 1024.0, time.perf_counter() - start


def bench_replay(shared_data: Path | None, repeats: int = 1) -> list[BenchRow]:
    """The whole replay (decode → sync → colour → map → review .rrd) on simulated LIGHT and DARK recordings:
    4 s each as recorded (start-up included), then looped to `REPLAY_THROUGHPUT_SECONDS` against the
    real-time targets, with the time per stage; each also with its frames at full resolution (the anchor: the
    replay's default is half) and its map's colour error both ways; then the peak memory of a replay of a
    recording 1 and 5 minutes long (memory must not grow with the length)."""
    import tempfile

    from calib.rig import save_rig
    from recorder.sim import default_rig, simulate
    from replay.demo import map_error
    from replay.run import replay_recording
    from replay.streams import REPLAY_RESOLUTION

    rows = []
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        rig = default_rig(3).rig
        rig_path = save_rig(rig, tmp / "rig.yaml")

        def fastest(path: Path, resolution: str = REPLAY_RESOLUTION):  # the least disturbed of `repeats`
            runs = []  # replays, with where its CPU went
            for _ in range(max(1, repeats)):
                with CpuSampler() as cpu:
                    runs.append((replay_recording([path], tmp / "replay.rrd", rig=rig,
                                                  resolution=resolution), cpu))
            best, cpu = max(runs, key=lambda run: run[0].realtime)
            return best, cpu.use

        for label, lux in (("LIGHT", 480.0), ("DARK", 0.5)):
            path = tmp / f"{label}.mcap"
            simulate(path, "eval", lux=lux, duration=REPLAY_SECONDS, seed=3)
            short, _ = fastest(path)
            rows.append(BenchRow(f"replay {label} ({lux:g} lx, {short.rotations} rotations, 4 cameras, with "
                                 "start-up)", short.realtime, "× real time"))
            looped = loop_recording(path, tmp / f"{label}_long.mcap", REPLAY_THROUGHPUT_SECONDS)
            best, cpu = fastest(looped)
            target = REPLAY_TARGETS[label]
            rows.append(BenchRow(f"replay {label}, looped to {REPLAY_THROUGHPUT_SECONDS:g} s ({best.rotations} "
                                 "rotations)", best.realtime, "× real time", f">= {target:g}", best.realtime >= target))
            per = max(best.rotations, 1)
            for stage, ms in best.stage_ms.items():
                rows.append(BenchRow(f"  {label}: {stage}", ms / per, "ms / rotation"))
            rows.append(BenchRow(f"  {label}: review .rrd", best.rrd_bytes / 1e6 / (best.recording_s / 60.0),
                                 "MB / min", "<= 50", best.rrd_bytes / 1e6 / (best.recording_s / 60.0) <= 50))
            rows += _cpu_rows(label, cpu, per, best.recording_s / per, target)
            anchor, _ = fastest(looped, "full")  # the anchor: frames at full resolution, and what half costs
            rows.append(BenchRow(f"replay {label}, looped, frames at full resolution (anchor)", anchor.realtime,
                                 "× real time"))
            for resolution in (REPLAY_RESOLUTION, "full"):
                ply, traj = tmp / "map.ply", tmp / "traj.txt"
                replay_recording([path], tmp / "replay.rrd", rig=rig, resolution=resolution, exports=[ply, traj])
                rows.append(BenchRow(f"  {label} {REPLAY_SECONDS:g} s, frames at {resolution} resolution: map median "
                                     "CIEDE2000 to the truth", map_error(path, ply, traj), "ΔE00"))
            looped.unlink()
        for minutes in (1.0, MEMORY_MINUTES):
            long = loop_recording(tmp / "LIGHT.mcap", tmp / f"long{minutes:g}.mcap", 60.0 * minutes)
            peak, wall = _peak_rss_mb(["replay", str(long), "--rig", str(rig_path), "-o", str(tmp / "long.rrd"),
                                       "--force"])
            rows.append(BenchRow(f"replay of a {minutes:g}-minute recording: peak memory", peak, "MB"))
            rows.append(BenchRow(f"replay of a {minutes:g}-minute recording: × real time", 60.0 * minutes / wall,
                                 "× real time"))
            long.unlink()
    return rows


def _cpu_rows(label: str, cpu: CpuUse, rotations: int, period_s: float, target: float) -> list[BenchRow]:
    """Processor time per rotation by job (the stages overlap, so these add up to more than the wall time
    a rotation takes), the cores kept busy, and the most CPU a rotation may take for `target` × real time
    on this machine's cores even if they were kept busy all the time (`cpu_use`)."""
    if not cpu.available:
        return []
    cores = available_cores()
    rows = [BenchRow(f"  {label}: CPU, {job}", 1000 * s / rotations, "ms / rotation")
            for job, s in sorted(cpu.seconds.items(), key=lambda item: -item[1])]
    total, budget = 1000 * cpu.total_s / rotations, 1000 * cores * period_s / target
    rows.append(BenchRow(f"  {label}: CPU in all ({target:g}× real time: {cores} cores × {1000 * period_s:.0f} ms "
                         f"/ {target:g} at most)", total, "ms / rotation", f"<= {budget:.0f}", total <= budget))
    rows.append(BenchRow(f"  {label}: cores kept busy", cpu.cores_busy, f"of {cores}"))
    return rows


ENHANCE_TARGET_FPS = 40.0  # 1280×720 on 2 cores (DESIGN.md)


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return float(line.split()[1]) / 1024.0
    return 0.0


def _cpu_seconds(fn: Callable[[], object], n: int) -> float:
    """Process CPU seconds for `n` calls of `fn` (what the work costs, whatever else the machine runs)."""
    start = time.process_time()
    for _ in range(n):
        fn()
    return time.process_time() - start


def bench_enhance(shared_data: Path | None, repeats: int = 3) -> list[BenchRow]:
    """Frames per second of the enhancement model at 1280×720 (frames as recorded, as `litmap enhance` runs
    it; the replay gives it frames decoded at half size by default) on this machine's cores, one stream and
    four (one batch per rotation, as the replay runs it), beside the baselines; the memory it takes."""
    import cv2

    from fusion.enhance import Enhancer
    from fusion.enhance.baselines import clahe, gamma_denoised, gamma_to
    from recorder.sim.pairs import HELD_OUT, load_pairs

    pairs = load_pairs(HELD_OUT)
    frames = [d for d in pairs.dark if d.shape == (720, 1280, 3)][:4]
    stream = [d for d, label in zip(pairs.dark, pairs.labels) if label.endswith("/cam_front")]
    before = _rss_mb()
    enhancer = Enhancer()
    enhancer(frames[0])
    memory = _rss_mb() - before
    cores = available_cores()
    side = stream[:cores] if len(stream) >= cores else [stream[0]] * cores
    one = best_rate(lambda: enhancer(side), len(side), repeats, 1.0)[0]
    alone = best_rate(lambda: enhancer(frames[0]), 1, repeats, 1.0)[0]
    four = best_rate(lambda: enhancer(frames), 4, repeats, 1.0)[0]
    cpu = min(_cpu_seconds(lambda: enhancer(frames[0]), 4) for _ in range(repeats)) / 4
    rows = [BenchRow(f"LitNet, one stream (1280×720; {cores} consecutive frames side by side, as `litmap enhance`)",
                     one, "frames/s", f">= {ENHANCE_TARGET_FPS:g}", one >= ENHANCE_TARGET_FPS),
            BenchRow("LitNet, one frame at a time (one core: a frame's latency)", alone, "frames/s"),
            BenchRow("LitNet, four streams (a batch of 4 per call)", four, "frames/s", f">= {ENHANCE_TARGET_FPS:g}",
                     four >= ENHANCE_TARGET_FPS),
            BenchRow("LitNet: CPU per frame (one core)", 1000 * cpu, "ms"),
            BenchRow(f"LitNet: frames/s its CPU cost allows on {cores} idle cores", cores / cpu, "frames/s",
                     f">= {ENHANCE_TARGET_FPS:g}", cores / cpu >= ENHANCE_TARGET_FPS),
            BenchRow("LitNet: memory in use (session and buffers)", memory, "MB")]
    target = 0.45
    for name, fn in (("gamma to the target brightness", lambda f: gamma_to(f, target)),
                     ("CLAHE", clahe), ("gamma + fastNlMeansDenoisingColored", lambda f: gamma_denoised(f, target))):
        cv2.setNumThreads(0)
        rate = best_rate(lambda fn=fn: fn(frames[0]), 1, repeats, 1.0 if "Nl" not in name else 0.1)[0]
        rows.append(BenchRow(f"baseline: {name}", rate, "frames/s"))
    return rows


def bench_calib(shared_data: Path | None, repeats: int = 1) -> list[BenchRow]:
    """Calibration accuracy and run times (`replay.bench_calib`)."""
    from .bench_calib import bench_calib as run

    return run(shared_data, repeats)


def bench_odometry(shared_data: Path | None, repeats: int = 1) -> list[BenchRow]:
    """Corridor odometry against KISS-ICP alone per scenario (`replay.bench_odometry`)."""
    from .bench_odometry import bench_odometry as run

    return run(shared_data, repeats)


BENCHES: dict[str, Callable[..., list[BenchRow]]] = {"decode": bench_decode, "recording": bench_recording,
                                                     "live": bench_live, "fusion": bench_fusion,
                                                     "enhance": bench_enhance, "replay": bench_replay,
                                                     "calib": bench_calib, "odometry": bench_odometry}
