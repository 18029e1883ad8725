"""Recorder benchmark (DESIGN.md target: 0 packets lost at 2x VLP-16 dual-return rate with 4 cameras).

Loopback load of 3016 packets/s for 30 s while four simulated 1280x720 MJPEG cameras run at 30 fps in the
recorder; prints packets lost, the recorder's CPU use (psutil) and MB/s written.

    .venv/bin/python tests/bench/bench_recorder.py [--seconds 30] [--rate 3016] [--cameras 4]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recorder"))
from record_harness import RecorderProcess, free_udp_ports, read_packets, recorded_files, rig_file  # noqa: E402

from calib.rig import CameraConfig  # noqa: E402
from recorder.record.cameras import PatternCamera  # noqa: E402
from recorder.velodyne import synthetic_puck  # noqa: E402


def _send(port: int, raw: np.ndarray, rate: float) -> tuple[int, float]:
    import socket

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t0 = time.perf_counter()
    sent = 0
    n = len(raw)
    while sent < n:
        due = min(n, int((time.perf_counter() - t0) * rate) + 1)
        while sent < due:
            sock.sendto(raw[sent].tobytes(), ("127.0.0.1", port))
            sent += 1
        time.sleep(0.002)
    sock.close()
    return sent, time.perf_counter() - t0


def _encode_cost(width: int, height: int, frames: int = 60) -> float:
    """CPU seconds per simulated frame: what a real MJPEG camera would not cost the recorder."""
    sim = PatternCamera(CameraConfig("bench", "testpattern:bench", width, height, 1000.0), {})
    t = time.process_time()
    for _ in range(frames):
        sim.read()
    return (time.process_time() - t) / frames


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--rate", type=float, default=3016.0)
    ap.add_argument("--cameras", type=int, default=4)
    args = ap.parse_args()
    n = int(args.seconds * args.rate)
    raw, _ = synthetic_puck(n / 754.0 + 0.01)
    raw = raw[:n]
    cams = [{"name": f"cam{i}", "source": f"testpattern:cam{i}", "width": 1280, "height": 720, "fps": 30}
            for i in range(args.cameras)]
    with tempfile.TemporaryDirectory(prefix="litmap-bench-") as tmp:
        tmp = Path(tmp)
        port, pos_port = free_udp_ports(2)
        rig = rig_file(tmp / "rig.yaml", port, pos_port, cams)
        rec = RecorderProcess(rig, tmp / "out", "--status-every", "10")
        rec.wait_ready()
        time.sleep(1.0)  # cameras up
        proc = psutil.Process(rec.proc.pid)
        cpu0, bytes0 = proc.cpu_times(), sum(f.stat().st_size for f in recorded_files(tmp / "out"))
        sent, took = _send(port, raw, args.rate)
        cpu1 = proc.cpu_times()
        bytes1 = sum(f.stat().st_size for f in recorded_files(tmp / "out"))
        code = rec.stop()
        files = recorded_files(tmp / "out")
        packets, _ = read_packets(files)
        cpu = (cpu1.user + cpu1.system - cpu0.user - cpu0.system) / took
        per_frame = _encode_cost(1280, 720)
        sim_cpu = per_frame * 30 * args.cameras
        lost = sent - len(packets)
        identical = packets.tobytes() == raw[:sent].tobytes()
        print(f"sent {sent} packets in {took:.1f} s ({sent / took:.0f}/s), {args.cameras} x 1280x720 "
              f"test-pattern cameras at 30 fps")
        print(f"packets lost: {lost} (recorded {len(packets)}, byte-identical in order: {identical})")
        print(f"recorder CPU: {100 * cpu:.0f}% of one core (of which simulated cameras' JPEG encoding "
              f"~{100 * sim_cpu:.0f}%: {1e3 * per_frame:.1f} ms/frame), {psutil.cpu_count()} cores")
        print(f"written: {(bytes1 - bytes0) / 1e6 / took:.1f} MB/s, {len(files)} file(s)")
        print(rec.stdout.strip())
        print(f"recorder exit code {code}")
        sys.exit(0 if lost == 0 and identical and code == 0 else 1)


if __name__ == "__main__":
    main()
