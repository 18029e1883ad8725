"""Recorder benchmark (DESIGN.md target: 0 packets lost at 2x VLP-16 dual-return rate with 4 cameras).

Loopback load of 3016 packets/s for 30 s while four simulated 1280x720 MJPEG cameras run at 30 fps in the
recorder; prints packets lost, the recorder's CPU use (psutil) and MB/s written. With `--live-view` the
same run is made twice, without and with the live view (and a client connected to it: Rerun's own viewer
saving the stream, or `--client chromium`, the web page in headless Chromium), and the recorder's CPU of
the two is compared: the view may cost the recorder process at most 10 % (the median over `--repeats`
alternating pairs; on a shared machine the CPU time of one and the same run varies by more than the
view costs). `--paired` runs the two recorders at the same time on the same packets instead, so that both
see the same machine load (at twice the load).

    .venv/bin/python tests/bench/bench_recorder.py [--seconds 30] [--rate 3016] [--cameras 4]
        [--live-view [--client rerun|chromium] [--repeats N] [--paired]]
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


def _send(ports: list[int], raw: np.ndarray, rate: float) -> tuple[int, float]:
    """Each packet to every port in turn, paced at `rate` (the recorders of a paired run get the same)."""
    import socket

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t0 = time.perf_counter()
    sent = 0
    n = len(raw)
    while sent < n:
        due = min(n, int((time.perf_counter() - t0) * rate) + 1)
        while sent < due:
            data = raw[sent].tobytes()
            for port in ports:
                sock.sendto(data, ("127.0.0.1", port))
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


def _frames_between(files: list[Path], t0_ns: int, t1_ns: int) -> int:
    """Camera frames the recorder received between two wall-clock times (their log times)."""
    from recorder.recording import RecordingReader, camera_image_topic

    n = 0
    for f in files:
        with RecordingReader(f) as reader:
            topics = [camera_image_topic(c) for c in reader.cameras()]
            n += sum(1 for m in reader.messages(topics) if t0_ns <= m.log_time_ns < t1_ns)
    return n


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


def run(args: argparse.Namespace, raw: np.ndarray, lives: list[bool]) -> list[dict]:
    """One loaded run of a recorder per entry of `lives` (with the live view and a client where True),
    all at once and fed the same packets; each one's CPU (and its view's and client's) over the send."""
    cams = [{"name": f"cam{i}", "source": f"testpattern:cam{i}", "width": 1280, "height": 720, "fps": 30}
            for i in range(args.cameras)]
    with tempfile.TemporaryDirectory(prefix="litmap-bench-") as tmp:
        runs: list[dict] = []
        try:
            return _run(args, raw, lives, cams, Path(tmp), runs)
        finally:  # whatever went wrong, no recorder, view or client outlives the run
            for r in runs:
                if r["client"]:
                    r["client"].close()
                if r["rec"].proc.poll() is None:
                    r["rec"].proc.kill()
                    r["rec"].proc.wait()


def _run(args: argparse.Namespace, raw: np.ndarray, lives: list[bool], cams: list[dict], tmp: Path,
         runs: list[dict]) -> list[dict]:
    """`run`'s body; `runs` is filled as recorders start, so that `run` can stop them whatever happens."""
    from live_harness import free_tcp_ports

    for i, live in enumerate(lives):
        port, pos_port = free_udp_ports(2)
        rig = rig_file(tmp / f"rig{i}.yaml", port, pos_port, cams)
        web = free_tcp_ports() if live else 0
        extra = ["--live-view", "--live-port", web] if live else []
        rec = RecorderProcess(rig, tmp / f"out{i}", "--status-every", "10", *extra)
        runs.append({"live": live, "port": port, "web": web, "rec": rec, "out": tmp / f"out{i}", "client": None})
    for r in runs:
        r["rec"].wait_ready()
        r["proc"] = psutil.Process(r["rec"].proc.pid)
        if r["live"]:
            end = time.monotonic() + 60
            while "live view on" not in r["rec"].stderr and time.monotonic() < end:
                time.sleep(0.1)
            r["client"] = _Client(args.client, r["web"], tmp)
    time.sleep(1.0)  # cameras up (and the clients connected)
    for r in runs:
        r["view"] = r["proc"].children(recursive=True)
        r["others"] = r["view"] + (r["client"].processes() if r["client"] else [])
        r["cpu0"], r["view0"] = r["proc"].cpu_times(), _cpu(r["view"])
        r["client0"] = _cpu(r["others"]) - r["view0"]
        r["bytes0"] = sum(f.stat().st_size for f in recorded_files(r["out"]))
    t_start = time.time_ns()
    sent, took = _send([r["port"] for r in runs], raw, args.rate)
    t_end = time.time_ns()
    for r in runs:
        r["cpu1"], r["view1"] = r["proc"].cpu_times(), _cpu(r["view"])
        r["client1"] = _cpu(r["others"]) - r["view1"]
        r["bytes1"] = sum(f.stat().st_size for f in recorded_files(r["out"]))
    time.sleep(1.0)  # what a loaded receive thread still has queued is received before the stop
    results = []
    for r in runs:
        if r["client"]:
            r["client"].close()
            r["client"] = None
        code = r["rec"].stop(timeout=180)  # a loaded writer first writes what it has queued
        files = recorded_files(r["out"])
        packets, _ = read_packets(files)
        c0, c1 = r["cpu0"], r["cpu1"]
        results.append({
            "fps": _frames_between(files, t_start, t_end) / took,
            "live": r["live"], "sent": sent, "took": took, "recorded": len(packets), "lost": sent - len(packets),
            "identical": packets.tobytes() == raw[:sent].tobytes(), "code": code,
            "stdout": r["rec"].stdout.strip(), "prefix": packets.tobytes() == raw[:len(packets)].tobytes(),
            "cpu": (c1.user + c1.system - c0.user - c0.system) / took,
            "view_cpu": (r["view1"] - r["view0"]) / took, "client_cpu": (r["client1"] - r["client0"]) / took,
            "mb_per_s": (r["bytes1"] - r["bytes0"]) / 1e6 / took, "files": len(files),
        })
    return results


def _report(label: str, r: dict, per_frame: float) -> None:
    print(f"[{label}] sent {r['sent']} packets in {r['took']:.1f} s ({r['sent'] / r['took']:.0f}/s)")
    tail = " (all at the end: still queued when the recorder stopped)" if r["lost"] and r["prefix"] else ""
    print(f"[{label}] packets lost: {r['lost']}{tail} (recorded {r['recorded']}, byte-identical in order: "
          f"{r['identical']})")
    print(f"[{label}] recorder CPU: {100 * r['cpu']:.0f}% of one core (of which simulated cameras' JPEG encoding "
          f"~{100 * r['fps'] * per_frame:.0f}%: {1e3 * per_frame:.1f} ms/frame), {psutil.cpu_count()} cores")
    print(f"[{label}] written: {r['mb_per_s']:.1f} MB/s, {r['files']} file(s); camera frames recorded: "
          f"{r['fps']:.1f}/s in all")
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
    ap.add_argument("--repeats", type=int, default=2, help="with --live-view: runs of each (the median cost counts)")
    ap.add_argument("--paired", action="store_true",
                    help="with --live-view: run the two at the same time on the same packets (twice the load)")
    args = ap.parse_args()
    n = int(args.seconds * args.rate)
    raw, _ = synthetic_puck(n / 754.0 + 0.01)
    raw = raw[:n]
    per_frame = _encode_cost(1280, 720)
    print(f"{args.cameras} x 1280x720 test-pattern cameras at 30 fps, {args.rate:.0f} packets/s for {args.seconds:g} s")
    if not args.live_view:
        (base,) = run(args, raw, [False])
        _report("no live view", base, per_frame)
        sys.exit(0 if base["lost"] == 0 and base["identical"] and base["code"] == 0 else 1)
    label = f"live view + {args.client} client"
    pairs = []
    for _ in range(args.repeats):
        if args.paired:  # at the same time, on the same packets: both see the same machine load
            pairs.append(tuple(run(args, raw, [False, True])))
        else:  # one after the other, alternating
            pairs.append((*run(args, raw, [False]), *run(args, raw, [True])))
    ok = True
    for i, (base, live) in enumerate(pairs):
        for name, r in (("no live view", base), (label, live)):
            _report(f"{i + 1}: {name}", r, per_frame)
            ok = ok and r["lost"] == 0 and r["identical"] and r["code"] == 0
        print(f"[{i + 1}: {label}] live-view process (and its Rerun server): {100 * live['view_cpu']:.1f}% of one "
              f"core; the client: {100 * live['client_cpu']:.1f}%")
    # A loaded machine starves the test-pattern cameras unevenly (a camera more than 1 s late skips
    # frames), so the with-view run's CPU is also given as if it had encoded the frames the other did.
    def same_frames(base: dict, live: dict) -> float:
        return live["cpu"] - (live["fps"] - base["fps"]) * per_frame

    raw_costs = sorted(live["cpu"] / base["cpu"] - 1 for base, live in pairs)
    costs = sorted(same_frames(base, live) / base["cpu"] - 1 for base, live in pairs)
    cost = costs[len(costs) // 2]
    within = cost <= LIVE_VIEW_MAX_COST
    how = "at the same time, on the same packets" if args.paired else "one after the other, alternating"
    print(f"packets lost: {sum(b['lost'] for b, _ in pairs)} without the view, {sum(v['lost'] for _, v in pairs)} "
          f"with it and a client connected ({len(pairs)} run(s) of each, {how})")
    print("recorder CPU (without -> with the view): "
          + ", ".join(f"{100 * b['cpu']:.0f}% -> {100 * v['cpu']:.0f}% ({b['fps']:.0f} -> {v['fps']:.0f} frames/s)"
                      for b, v in pairs) + " of one core")
    print(f"live view's cost to the recorder process, as measured: "
          f"{', '.join(f'{100 * c:+.1f}%' for c in raw_costs)}")
    print(f"live view's cost to the recorder process, for the same frames: {100 * cost:+.1f}% CPU (median of "
          f"{', '.join(f'{100 * c:+.1f}%' for c in costs)}; target <= +{100 * LIVE_VIEW_MAX_COST:.0f}%: "
          f"{'yes' if within else 'NO'})")
    ok = ok and within
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
