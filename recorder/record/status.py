"""What the recorder tells the operator and the recording about its own health, and when it must stop.

The same once-a-second snapshot feeds the console status line and ``/diagnostics``, so what the operator
saw on site is what the reviewer finds in the file.
"""

from __future__ import annotations

import shutil
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from recorder.recording import DiagnosticStatus

from .cameras import CameraCounters
from .udp import UdpCounters
from .writer import WriterCounters

OK, WARN, ERROR = 0, 1, 2


@dataclass
class Snapshot:
    """Rates over the last interval and totals; what one status line and one DiagnosticArray show."""

    packets_per_s: float = 0.0
    position_per_s: float = 0.0
    fps: dict[str, float] = field(default_factory=dict)
    mb_written: float = 0.0
    disk_free_mb: float = 0.0


class Monitor:
    """Turns the threads' counters into rates, a status line and diagnostics; decides on low disk."""

    def __init__(
        self,
        out_dir: Path,
        lidar: UdpCounters,
        position: UdpCounters,
        cameras: dict[str, CameraCounters],
        writer: WriterCounters,
        min_free_mb: float,
    ) -> None:
        self.out_dir, self.lidar, self.position, self.cameras, self.writer = out_dir, lidar, position, cameras, writer
        self.min_free_mb = min_free_mb
        self.snapshot = Snapshot()
        self._prev: tuple[float, int, int, dict[str, int]] | None = None
        self._diag: list[DiagnosticStatus] = []

    def tick(self) -> Snapshot:
        now = time.monotonic()
        frames = {n: c.frames for n, c in self.cameras.items()}
        s = Snapshot(fps={n: 0.0 for n in frames})
        if self._prev is not None:
            t0, p0, q0, f0 = self._prev
            dt = max(now - t0, 1e-6)
            s.packets_per_s = (self.lidar.received - p0) / dt
            s.position_per_s = (self.position.received - q0) / dt
            s.fps = {n: (frames[n] - f0.get(n, 0)) / dt for n in frames}
        self._prev = (now, self.lidar.received, self.position.received, frames)
        s.mb_written = self.writer.bytes_written / 1e6
        try:
            s.disk_free_mb = shutil.disk_usage(self.out_dir).free / 1e6
        except OSError:
            s.disk_free_mb = float("nan")
        self.snapshot = s
        self._diag = self._diagnostics(s)
        return s

    @property
    def drops(self) -> int:
        return self.lidar.kernel_drops + self.position.kernel_drops + self.writer.lost_by_gaps

    def disk_low(self) -> bool:
        return self.snapshot.disk_free_mb < self.min_free_mb

    def line(self) -> str:
        s = self.snapshot
        cams = " ".join(f"{n} {fps:4.1f}" + ("!" if self.cameras[n].state != "recording" else "")
                        for n, fps in s.fps.items())
        return (f"lidar {s.packets_per_s:6.0f} pkt/s  pos {s.position_per_s:3.0f}/s  fps [{cams}]  "
                f"drops {self.drops} (kernel {self.lidar.kernel_drops}, gaps {self.writer.lost_by_gaps})  "
                f"{s.mb_written:8.1f} MB  free {s.disk_free_mb / 1e3:6.1f} GB")

    def diagnostics(self) -> list[DiagnosticStatus]:
        return list(self._diag)

    def _diagnostics(self, s: Snapshot) -> list[DiagnosticStatus]:
        lid, w = self.lidar, self.writer
        lost = lid.kernel_drops + w.lost_by_gaps
        out = [DiagnosticStatus(
            "litmap recorder: lidar", WARN if lost or lid.errors else OK,
            f"{lost} packets lost" if lost else ("no packets" if not lid.received else "ok"), "velodyne",
            {"packets_per_s": f"{s.packets_per_s:.1f}", "packets": str(lid.received),
             "kernel_drops": str(lid.kernel_drops), "lost_by_gaps": str(w.lost_by_gaps),
             "foreign_packets": str(lid.foreign), "wrong_size": str(lid.wrong_size),
             "socket_errors": str(lid.errors), "last_error": lid.last_error, "rcvbuf": str(lid.rcvbuf)})]
        pos = self.position
        out.append(DiagnosticStatus(
            "litmap recorder: position", WARN if pos.kernel_drops or pos.errors else OK, "ok", "velodyne",
            {"packets_per_s": f"{s.position_per_s:.1f}", "packets": str(pos.received),
             "kernel_drops": str(pos.kernel_drops), "foreign_packets": str(pos.foreign)}))
        for name, c in self.cameras.items():
            level = OK if c.state == "recording" else (WARN if c.state in ("starting", "ended") else ERROR)
            out.append(DiagnosticStatus(
                f"litmap recorder: camera {name}", level, c.message or c.state, name,
                {"state": c.state, "fps": f"{s.fps.get(name, 0.0):.2f}", "frames": str(c.frames),
                 "failures": str(c.failures), "queue_drops": str(c.queue_drops),
                 "mjpeg_passthrough": str(c.passthrough).lower()}))
        out.append(DiagnosticStatus(
            "litmap recorder: writer", WARN if w.errors or self.disk_low() else OK,
            w.last_error or "ok", "",
            {"file": w.files[-1] if w.files else "", "files": str(len(w.files)), "mb_written": f"{s.mb_written:.1f}",
             "disk_free_mb": f"{s.disk_free_mb:.0f}", "errors": str(w.errors)}))
        return out


class StopSignal:
    """SIGINT / SIGTERM set an event instead of raising, so the main loop finalises the file itself."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.reason = ""
        self._old: dict[int, object] = {}

    def set(self, reason: str) -> None:
        if not self.event.is_set():
            self.reason = reason
            self.event.set()

    def __enter__(self) -> StopSignal:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, lambda n, _f: self.set(f"stopped by {signal.Signals(n).name}"))
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
