"""What the recorder tells the operator and the recording about its own health, and when it must stop.

The same once-a-second snapshot feeds the console status line and ``/diagnostics``, so what the operator
saw on site is what the reviewer finds in the file.
"""

from __future__ import annotations

import os
import shutil
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from recorder.liveview.feed import LiveFeed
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
    mb_per_s: float = 0.0  # written over the interval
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
        sensor_ip: str | None = None,
        live: LiveFeed | None = None,
    ) -> None:
        self.live = live
        self.out_dir, self.lidar, self.position, self.cameras, self.writer = out_dir, lidar, position, cameras, writer
        self.min_free_mb = min_free_mb
        self.sensor_ip = sensor_ip
        self.snapshot = Snapshot()
        self._prev: tuple[float, int, int, dict[str, int], int] | None = None
        self._diag: list[DiagnosticStatus] = []
        self._alerted: set[str] = set()

    def tick(self) -> Snapshot:
        now = time.monotonic()
        frames = {n: c.frames for n, c in self.cameras.items()}
        s = Snapshot(fps={n: 0.0 for n in frames})
        written = self.writer.bytes_written
        if self._prev is not None:
            t0, p0, q0, f0, b0 = self._prev
            dt = max(now - t0, 1e-6)
            s.packets_per_s = (self.writer.packets - p0) / dt
            s.position_per_s = (self.position.received - q0) / dt
            s.fps = {n: (frames[n] - f0.get(n, 0)) / dt for n in frames}
            s.mb_per_s = (written - b0) / 1e6 / dt
        self._prev = (now, self.writer.packets, self.position.received, frames, written)
        s.mb_written = written / 1e6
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
        """Below --min-free (a free space that cannot be read, NaN, is not low: the writer reports a
        disk that is really gone)."""
        return self.snapshot.disk_free_mb < self.min_free_mb

    @property
    def foreign(self) -> int:
        return self.lidar.foreign + self.position.foreign

    @property
    def wrong_size(self) -> int:
        return self.lidar.wrong_size + self.position.wrong_size

    def line(self) -> str:
        s = self.snapshot
        cams = " ".join(f"{n} {fps:4.1f}" + ("!" if self.cameras[n].state != "recording" else "")
                        for n, fps in s.fps.items())
        return (f"lidar {s.packets_per_s:6.0f} pkt/s  pos {s.position_per_s:3.0f}/s  fps [{cams}]  "
                f"drops {self.drops} (kernel {self.lidar.kernel_drops}, gaps {self.writer.lost_by_gaps})  "
                f"ignored {self.foreign} foreign, {self.wrong_size} wrong size, {self.writer.invalid} invalid  "
                f"{s.mb_written:8.1f} MB  free {s.disk_free_mb / 1e3:6.1f} GB" + self._live_part())

    def _live_part(self) -> str:
        if self.live is None:
            return ""
        if self.live.state == "stopped":
            return "  view STOPPED"
        dropped = f", {self.live.dropped} dropped" if self.live.dropped else ""
        return f"  view {self.live.status_word()}{dropped}"

    def alerts(self) -> list[str]:
        """Warnings the operator must see once, the moment they first apply (then the counts go on the
        status line): packets refused for their address, size or content."""
        out = []
        if self.foreign and "foreign" not in self._alerted:
            self._alerted.add("foreign")
            out.append(foreign_message(self.lidar, self.position, self.sensor_ip))
        if self.wrong_size and "size" not in self._alerted:
            self._alerted.add("size")
            out.append(f"packets of the wrong size on the Velodyne ports ignored ({self.wrong_size} so far)")
        if self.writer.invalid and "invalid" not in self._alerted:
            self._alerted.add("invalid")
            out.append(f"{self.writer.invalid} packet(s) no Velodyne sends (bad block flag, azimuth or header byte) "
                       "kept apart on /velodyne_packets_invalid, not counted as data")
        return out

    def diagnostics(self) -> list[DiagnosticStatus]:
        return list(self._diag)

    def _diagnostics(self, s: Snapshot) -> list[DiagnosticStatus]:
        lid, w = self.lidar, self.writer
        lost = lid.kernel_drops + w.lost_by_gaps
        out = [DiagnosticStatus(
            "litmap record: lidar", WARN if lost or lid.errors else OK,
            f"{lost} packets lost" if lost else ("no packets" if not lid.received else "ok"), "velodyne",
            {"packets_per_s": f"{s.packets_per_s:.1f}", "packets": str(lid.received),
             "valid_packets": str(w.packets), "invalid_packets": str(w.invalid),
             "invalid_stored": str(w.invalid_stored),
             "kernel_drops": str(lid.kernel_drops), "lost_by_gaps": str(w.lost_by_gaps),
             "foreign_packets": str(lid.foreign), "wrong_size": str(lid.wrong_size),
             "socket_errors": str(lid.errors), "last_error": lid.last_error, "rcvbuf": str(lid.rcvbuf)})]
        pos = self.position
        out.append(DiagnosticStatus(
            "litmap record: position", WARN if pos.kernel_drops or pos.errors else OK, "ok", "velodyne",
            {"packets_per_s": f"{s.position_per_s:.1f}", "packets": str(pos.received),
             "kernel_drops": str(pos.kernel_drops), "foreign_packets": str(pos.foreign),
             "wrong_size": str(pos.wrong_size)}))
        for name, c in self.cameras.items():
            level = OK if c.state == "recording" else (WARN if c.state in ("starting", "ended") else ERROR)
            out.append(DiagnosticStatus(
                f"litmap record: camera {name}", level, c.message or c.state, name,
                {"state": c.state, "fps": f"{s.fps.get(name, 0.0):.2f}", "frames": str(c.frames),
                 "failures": str(c.failures), "queue_drops": str(c.queue_drops),
                 "mjpeg_passthrough": str(c.passthrough).lower()}))
        out.append(DiagnosticStatus(
            "litmap record: writer", WARN if w.errors or self.disk_low() else OK,
            w.last_error or "ok", "",
            {"file": w.files[-1] if w.files else "", "files": str(len(w.files)), "mb_written": f"{s.mb_written:.1f}",
             "disk_free_mb": f"{s.disk_free_mb:.0f}", "errors": str(w.errors)}))
        if self.live is not None:
            v = self.live
            out.append(DiagnosticStatus(
                "litmap record: live view", WARN if v.state == "stopped" else OK,
                f"stopped: {v.why}" if v.state == "stopped" else v.state, "",
                {"state": v.state, "updates_sent": str(v.sent), "dropped": str(v.dropped)}))
        return out


def foreign_message(lidar: UdpCounters, position: UdpCounters, sensor_ip: str | None) -> str:
    """`1902 packets from 127.0.0.1 ignored: not the sensor IP 192.0.2.7`, for every address seen."""
    sources: dict[str, int] = {}
    for c in (lidar, position):
        for addr, n in dict(c.foreign_sources).items():  # a copy: the receive thread may add an address
            sources[addr] = sources.get(addr, 0) + n
    total = lidar.foreign + position.foreign
    named = ", ".join(f"{n} from {addr}" for addr, n in sorted(sources.items(), key=lambda kv: -kv[1]))
    if sum(sources.values()) < total:
        named += f", {total - sum(sources.values())} from other addresses"
    head = f"{total} packets from {next(iter(sources))}" if len(sources) == 1 and sum(sources.values()) == total \
        else f"{total} packets ({named})"
    return f"{head} ignored: not the sensor IP {sensor_ip} (lidar.sensor_ip / --sensor-ip)"


class StopSignal:
    """SIGINT / SIGTERM set an event instead of raising, so the main loop finalises the file itself.

    With `restore=False` (the `litmap record` process) the handlers stay after the session: an operator
    pressing Ctrl-C three times must not turn a clean exit 0 into death by SIGINT while the summary prints.
    The handler itself takes no lock: it runs between any two bytecodes of the main thread, which may be
    inside `Event.wait` holding the event's lock, or inside the handler of the previous Ctrl-C (measured: three
    quick Ctrl-Cs deadlocked one run in four). It writes the signal to a pipe; a relay thread sets the event.
    """

    def __init__(self, restore: bool = True) -> None:
        self.event = threading.Event()
        self.reason = ""
        self.restore = restore
        self._old: dict[int, object] = {}
        self._pipe: tuple[int, int] | None = None

    def set(self, reason: str) -> None:
        if not self.event.is_set():
            self.reason = reason
            self.event.set()

    def __enter__(self) -> StopSignal:
        if threading.current_thread() is threading.main_thread():
            self._pipe = os.pipe()
            os.set_blocking(self._pipe[1], False)
            threading.Thread(target=self._relay, args=(self._pipe[0],), name="stop-signal", daemon=True).start()
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._on_signal)
        return self

    def _on_signal(self, signum: int, _frame: object) -> None:
        try:
            os.write(self._pipe[1], bytes([signum]))  # type: ignore[index]
        except OSError:  # the pipe full (the relay is behind) or closed: a stop is on its way or done
            pass

    def _relay(self, fd: int) -> None:
        try:
            while data := os.read(fd, 1):
                self.set(f"stopped by {signal.Signals(data[0]).name}")
        except OSError:
            pass
        finally:
            os.close(fd)

    def __exit__(self, *exc: object) -> None:
        if self.restore:
            for sig, old in self._old.items():
                signal.signal(sig, old)
            if self._pipe is not None:  # the relay reads end-of-file and ends
                os.close(self._pipe[1])
                self._pipe = None
