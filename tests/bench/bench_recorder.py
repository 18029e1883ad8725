"""Recorder benchmark (DESIGN.md target: 0 packets lost at 2x VLP-16 dual-return rate with 4 cameras).

Loopback load of 3016 packets/s for 30 s while four simulated 1280x720 MJPEG cameras run at 30 fps in the
recorder; prints packets lost, the recorder's CPU use (psutil) and MB/s written. With `--live-view` the
same run is made twice, without and with the live view (and a client connected to it: Rerun's own viewer
saving the stream, or `--client chromium`, the web page in headless Chromium), and the recorder's CPU of
the two is compared: the view may cost the recorder process at most 10 %.

    .venv/bin/python tests/bench/bench_recorder.py [--seconds 30] [--rate 3016] [--cameras 4]
        [--live-view [--client rerun|chromium] [--repeats 2]]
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
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from record_harness import RecorderProcess, free_udp_ports, read_packets, recorded_files, rig_file  # noqa: E402

from calib.rig import CameraConfig  # noqa: E402
from recorder.record.cameras import PatternCamera  # noqa: E402
from recorder.velodyne import synthetic_puck  # noqa: E402

LIVE_VIEW_MAX_COST = 0.10  # the recorder process's CPU with the view on, over the same run without it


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


def _cpu(procs: list[psutil.Process]) -> float:
    total = 0.0
    for p in procs:
        try:
            t = p.cpu_times()
            total += t.user + t.system
        except psutil.NoSuchProcess:
            pass
    return total


class _Client:
    """What looks at the live view during the run: Rerun's viewer saving the stream, or Chromium."""

    def __init__(self, kind: str, web_port: int, tmp: Path) -> None:
        self.kind, self.proc, self._pw = kind, None, None
        if kind == "rerun":
            from live_harness import RerunClient

            self._rerun = RerunClient("127.0.0.1", web_port + 1, tmp / "client.rrd")
            self.proc = psutil.Process(self._rerun.proc.pid)
        else:
            from conftest import CHROMIUM, CHROMIUM_ARGS
            from playwright.sync_api import sync_playwright

            from recorder.liveview.feed import LiveViewOptions, page_url

            self._pw = sync_playwright().start()
            self._browser = self._pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            self._page = self._browser.new_page(viewport={"width": 1280, "height": 800})
            self._page.goto(page_url(LiveViewOptions("127.0.0.1", web_port)))

    def processes(self) -> list[psutil.Process]:
        if self.proc is not None:
            return [self.proc]
        me = psutil.Process()
        return [p for p in me.children(recursive=True) if "chrom" in p.name()]

    def close(self) -> None:
        if self._pw is not None:
            self._browser.close()
            self._pw.stop()
        else:
            self._rerun.close()


def run(args: argparse.Namespace, raw: np.ndarray, live: bool) -> dict:
    """One loaded run; the recorder's CPU (and the view's and client's, with `live`) over the send."""
    cams = [{"name": f"cam{i}", "source": f"testpattern:cam{i}", "width": 1280, "height": 720, "fps": 30}
            for i in range(args.cameras)]
    with tempfile.TemporaryDirectory(prefix="litmap-bench-") as tmp:
        tmp = Path(tmp)
        port, pos_port = free_udp_ports(2)
        rig = rig_file(tmp / "rig.yaml", port, pos_port, cams)
        extra: list[object] = []
        client = None
        if live:
            from live_harness import free_tcp_ports

            web = free_tcp_ports()
            extra = ["--live-view", "--live-port", web]
        rec = RecorderProcess(rig, tmp / "out", "--status-every", "10", *extra)
        rec.wait_ready()
        proc = psutil.Process(rec.proc.pid)
        if live:
            end = time.monotonic() + 60
            while "live view on" not in rec.stderr and time.monotonic() < end:
                time.sleep(0.1)
            client = _Client(args.client, web, tmp)
        time.sleep(1.0)  # cameras up (and the client connected)
        view = proc.children(recursive=True)
        others = view + (client.processes() if client else [])
        cpu0, bytes0 = proc.cpu_times(), sum(f.stat().st_size for f in recorded_files(tmp / "out"))
        view0, client0 = _cpu(view), _cpu(others) - _cpu(view)
        sent, took = _send(port, raw, args.rate)
        cpu1 = proc.cpu_times()
        view1, client1 = _cpu(view), _cpu(others) - _cpu(view)
        bytes1 = sum(f.stat().st_size for f in recorded_files(tmp / "out"))
        time.sleep(1.0)  # what a loaded receive thread still has queued is received before the stop
        if client:
            client.close()
        code = rec.stop()
        packets, _ = read_packets(recorded_files(tmp / "out"))
        return {
            "sent": sent, "took": took, "recorded": len(packets), "lost": sent - len(packets),
            "identical": packets.tobytes() == raw[:sent].tobytes(), "code": code, "stdout": rec.stdout.strip(),
            "prefix": packets.tobytes() == raw[:len(packets)].tobytes(),
            "cpu": (cpu1.user + cpu1.system - cpu0.user - cpu0.system) / took,
            "view_cpu": (view1 - view0) / took, "client_cpu": (client1 - client0) / took,
            "mb_per_s": (bytes1 - bytes0) / 1e6 / took, "files": len(recorded_files(tmp / "out")),
        }


def _report(label: str, r: dict, sim_cpu: float, per_frame: float) -> None:
    print(f"[{label}] sent {r['sent']} packets in {r['took']:.1f} s ({r['sent'] / r['took']:.0f}/s)")
    tail = " (all at the end: still queued when the recorder stopped)" if r["lost"] and r["prefix"] else ""
    print(f"[{label}] packets lost: {r['lost']}{tail} (recorded {r['recorded']}, byte-identical in order: "
          f"{r['identical']})")
    print(f"[{label}] recorder CPU: {100 * r['cpu']:.0f}% of one core (of which simulated cameras' JPEG encoding "
          f"~{100 * sim_cpu:.0f}%: {1e3 * per_frame:.1f} ms/frame), {psutil.cpu_count()} cores")
    print(f"[{label}] written: {r['mb_per_s']:.1f} MB/s, {r['files']} file(s)")
    for line in r["stdout"].splitlines():
        print(f"[{label}] {line}")
    print(f"[{label}] recorder exit code {r['code']}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--rate", type=float, default=3016.0)
    ap.add_argument("--cameras", type=int, default=4)
    ap.add_argument("--live-view", action="store_true", help="compare the same run without and with the live view")
    ap.add_argument("--client", choices=["rerun", "chromium"], default="rerun",
                    help="what is connected to the live view (with --live-view)")
    ap.add_argument("--repeats", type=int, default=2,
                    help="with --live-view: runs of each, alternating; the least disturbed (lowest CPU) is kept")
    args = ap.parse_args()
    n = int(args.seconds * args.rate)
    raw, _ = synthetic_puck(n / 754.0 + 0.01)
    raw = raw[:n]
    per_frame = _encode_cost(1280, 720)
    sim_cpu = per_frame * 30 * args.cameras
    print(f"{args.cameras} x 1280x720 test-pattern cameras at 30 fps, {args.rate:.0f} packets/s for {args.seconds:g} s")
    if not args.live_view:
        base = run(args, raw, live=False)
        _report("no live view", base, sim_cpu, per_frame)
        sys.exit(0 if base["lost"] == 0 and base["identical"] and base["code"] == 0 else 1)
    label = f"live view + {args.client} client"
    runs: dict[str, list[dict]] = {"no live view": [], label: []}
    for _ in range(args.repeats):  # alternating, so that both see the same machine load
        runs["no live view"].append(run(args, raw, live=False))
        runs[label].append(run(args, raw, live=True))
    ok = True
    for name, results in runs.items():
        cpus = ", ".join(f"{100 * r['cpu']:.0f}%" for r in results)
        for r in results:
            _report(name, r, sim_cpu, per_frame)
            ok = ok and r["lost"] == 0 and r["identical"] and r["code"] == 0
        print(f"[{name}] packets lost over {len(results)} run(s): {sum(r['lost'] for r in results)}; recorder CPU "
              f"{cpus}")
    base = min(runs["no live view"], key=lambda r: r["cpu"])
    live = min(runs[label], key=lambda r: r["cpu"])
    cost = live["cpu"] / base["cpu"] - 1
    print(f"[{label}] live-view process (and its Rerun server): {100 * live['view_cpu']:.1f}% of one core; "
          f"the client: {100 * live['client_cpu']:.1f}%")
    within = cost <= LIVE_VIEW_MAX_COST
    print(f"live view's cost to the recorder process: {100 * cost:+.1f}% CPU (least disturbed runs: "
          f"{100 * base['cpu']:.0f}% -> {100 * live['cpu']:.0f}% of one core; target <= "
          f"+{100 * LIVE_VIEW_MAX_COST:.0f}%: {'yes' if within else 'NO'})")
    ok = ok and within
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
