"""One recording session: opens sockets, cameras and the writer, runs until told to stop, finalises.

Everything that can be checked before the first packet (output folder, ports) is checked first, so a
mistake on site costs one clear line, not an empty file. After that no single failure stops the session.
"""

from __future__ import annotations

import platform
import queue
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from calib.rig import Rig
from recorder.liveview.feed import LiveFeed, LiveViewOptions, check_ports
from recorder.liveview.protocol import (
    PLOT_DISK_FREE,
    PLOT_DROPPED,
    PLOT_FPS,
    PLOT_LOST,
    PLOT_PACKETS,
    PLOT_WRITE,
    STATS_TIME,
)
from recorder.recording import (
    META_LIDAR_MODEL,
    META_RECORDER_VERSION,
    META_RIG,
    META_SOURCE,
    RECORDER_VERSION,
    DiagnosticStatus,
)
from recorder.velodyne.packet import PACKET_SIZE, POSITION_PACKET_SIZE

from .cameras import CameraThread
from .status import Monitor, StopSignal, foreign_message
from .udp import RecorderError, UdpReceiver, open_udp_socket
from .writer import DIAGNOSTICS, IMAGE, LIDAR, POSITION, STOP, Writer

MAX_PENDING_IMAGE_BYTES = 512 << 20  # frames beyond this are dropped (and counted) rather than exhaust memory


@dataclass
class RecordOptions:
    out_dir: Path
    duration_s: float | None = None
    split_size_mb: float | None = None
    split_duration_s: float | None = None
    bind: str | None = None
    data_port: int | None = None
    position_port: int | None = None
    sensor_ip: str | None = None
    min_free_mb: float = 500.0
    status_every_s: float | None = None  # None: every second on a terminal, every 5 s otherwise
    keep_signal_handlers: bool = False  # the command's own process: later SIGINTs must not abort the exit
    live_view: LiveViewOptions | None = None  # serve the live view (a separate process) while recording


@dataclass
class RecordResult:
    files: list[str]
    packets: int
    position_packets: int
    images: dict[str, int]
    kernel_drops: int
    lost_by_gaps: int
    invalid: int = 0  # right-sized packets that fail validation (kept apart up to a rate, else counted)
    invalid_stored: int = 0
    wrong_size: int = 0
    foreign: int = 0
    foreign_message: str = ""  # "1902 packets from 127.0.0.1 ignored: not the sensor IP …", when foreign
    camera_failures: dict[str, list[str]] = field(default_factory=dict)
    stop_reason: str = ""
    problems: list[str] = field(default_factory=list)
    live_view: str = ""  # what became of the live view, when there was one


def check_writable(out_dir: Path) -> None:
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out_dir, prefix=".litmap-write-test-"):
            pass
    except OSError as err:
        raise RecorderError(f"output folder {out_dir} is not writable: {err.strerror or err}") from None


def expected_rate(rig: Rig) -> float:
    """Rough bytes/s of a session, to size compressed chunks for about half a second of data."""
    lidar = (1508 if rig.lidar.return_mode == "dual" else 754) * (PACKET_SIZE + 10)
    cams = sum(c.width * c.height * c.fps * 0.2 for c in rig.cameras)  # ~1.6 bits per pixel of MJPEG
    return lidar + cams


class Recorder:
    """Runs one session; ``console`` receives status lines and events (``\\r``-prefixed: overwrite)."""

    def __init__(self, rig: Rig, rig_text: str, opts: RecordOptions,
                 console: Callable[[str], None] | None = None) -> None:
        self.rig, self.rig_text, self.opts = rig, rig_text, opts
        self.console = console or (lambda s: print(s, file=sys.stderr, flush=True))
        self.stop = StopSignal(restore=not opts.keep_signal_handlers)
        self.q: queue.SimpleQueue = queue.SimpleQueue()
        self.problems: list[str] = []
        self.live: LiveFeed | None = None

    def _image_sink(self, camera: str, jpeg: bytes, stamp: int, exposure: tuple[float, float] | None = None) -> bool:
        w = self.writer
        with w.pending_lock:
            if w.image_bytes_pending > MAX_PENDING_IMAGE_BYTES:
                return False
            w.image_bytes_pending += len(jpeg)
        self.q.put((IMAGE, camera, jpeg, stamp, exposure))
        if self.live is not None:
            self.live.image(camera, jpeg, stamp)
        return True

    def _camera_event(self, camera: str, level: int, message: str) -> None:
        self.console(("litmap: warning: " if level else "litmap: note: ") + message)
        status = DiagnosticStatus(f"litmap record: camera {camera}", level, message, camera)
        stamp = time.time_ns()
        self.q.put((DIAGNOSTICS, stamp, [status]))
        if self.live is not None:
            self.live.diagnostics(stamp, [status])

    def _fatal(self, message: str) -> None:
        self.problems.append(message)
        self.console(f"litmap: error: {message}")
        self.stop.set(message)

    def run(self) -> RecordResult:
        o, lid = self.opts, self.rig.lidar
        bind = o.bind or lid.bind_address
        data_port = o.data_port or lid.data_port
        position_port = o.position_port or lid.position_port
        sensor_ip = o.sensor_ip or lid.sensor_ip
        if data_port == position_port:
            raise RecorderError(f"data and position ports are both {data_port}")
        check_writable(o.out_dir)
        if o.live_view is not None:
            check_ports(o.live_view)
            self.live = LiveFeed(o.live_view, lid.model, [c.name for c in self.rig.cameras])
        data_sock, _ = open_udp_socket(bind, data_port)
        try:
            pos_sock, _ = open_udp_socket(bind, position_port)
        except RecorderError:
            data_sock.close()
            raise
        metadata = {
            META_RIG: self.rig_text, META_RECORDER_VERSION: RECORDER_VERSION, META_LIDAR_MODEL: lid.model,
            META_SOURCE: "litmap record", "hostname": platform.node(), "bind": f"{bind}:{data_port}/{position_port}",
            "sensor_ip": sensor_ip or "any", "session_start_ns": str(time.time_ns()),
        }
        split = int(o.split_size_mb * 1e6) if o.split_size_mb else None
        chunk = int(min(max(expected_rate(self.rig) * 0.5, 256 << 10), 8 << 20))
        halt = self.stop.event
        put = self.q.put
        self.data_rx = UdpReceiver("data", data_sock, lambda s, d: put((LIDAR, s, d)), packet_size=PACKET_SIZE,
                                   sensor_ip=sensor_ip, stop=halt)
        self.pos_rx = UdpReceiver("position", pos_sock, lambda s, d: put((POSITION, s, d)),
                                  packet_size=POSITION_PACKET_SIZE, sensor_ip=sensor_ip, stop=halt)
        self.cameras = [CameraThread(c, self._image_sink, self._camera_event, halt) for c in self.rig.cameras]
        self.monitor: Monitor
        try:
            self.writer = Writer(self.q, o.out_dir, metadata=metadata, cameras=self.rig.cameras,
                                 diagnostics=lambda: self.monitor.diagnostics(), on_fatal=self._fatal,
                                 split_size=split, split_duration_s=o.split_duration_s, chunk_size=chunk,
                                 frame_id=lid.frame_id, preview=self.live.lidar if self.live else None)
        except Exception:
            data_sock.close()
            pos_sock.close()
            raise
        self.monitor = Monitor(o.out_dir, self.data_rx.counters, self.pos_rx.counters,
                               {t.cfg.name: t.counters for t in self.cameras}, self.writer.counters, o.min_free_mb,
                               sensor_ip, self.live)
        self.monitor.tick()
        with self.stop:
            if self.live is not None:
                self.live.start()  # from this (main) thread: the view's death-with-parent signal is tied to it
            for t in (self.data_rx, self.pos_rx, self.writer, *self.cameras):
                t.start()
            self.console(f"litmap: recording to {self.writer.counters.files[0]} (UDP {bind}:{data_port} and "
                         f":{position_port}, {len(self.cameras)} camera(s)); Ctrl-C stops")
            self._loop()
            self._shutdown()
        return self._result()

    def _loop(self) -> None:
        o = self.opts
        tty = sys.stderr.isatty()
        every = o.status_every_s or (1.0 if tty else 5.0)
        start = last_line = time.monotonic()
        while not self.stop.event.wait(max(0.0, 1.0 - (time.monotonic() - start) % 1.0)):
            self.monitor.tick()
            for alert in self.monitor.alerts():
                self.console(f"litmap: warning: {alert}")
            if self.live is not None:
                self._feed_live()
            now = time.monotonic()
            if now - last_line >= every - 1e-3:
                last_line = now
                self.console(("\r" if tty else "") + self.monitor.line())
            if self.monitor.disk_low():
                self._fatal(f"disk nearly full ({self.monitor.snapshot.disk_free_mb:.0f} MB free, "
                            f"limit {o.min_free_mb:.0f} MB): stopping")
            if o.duration_s is not None and now - start >= o.duration_s:
                self.stop.set(f"duration {o.duration_s:g} s reached")
            if not self.writer.is_alive():
                self.stop.set("writer stopped")

    def _feed_live(self) -> None:
        """The once-a-second plots and diagnostics for the live view, and what it has to say."""
        live, m, s = self.live, self.monitor, self.monitor.snapshot
        for line in live.poll():
            self.console(line)
        live.stats({
            STATS_TIME: time.time(), PLOT_PACKETS: s.packets_per_s, PLOT_LOST: m.drops,
            PLOT_FPS: s.fps, PLOT_DROPPED: {n: c.queue_drops for n, c in m.cameras.items()},
            PLOT_DISK_FREE: s.disk_free_mb / 1e3, PLOT_WRITE: s.mb_per_s})
        live.diagnostics(time.time_ns(), m.diagnostics())

    def _shutdown(self) -> None:
        for t in (self.data_rx, self.pos_rx):
            t.join(timeout=2.0)
        for t in self.cameras:
            t.join(timeout=3.0)  # a camera stuck in the driver is abandoned (daemon), not waited for
        self.monitor.tick()
        self.q.put((STOP,))
        self.writer.join()
        if self.live is not None:
            self.live.close()

    def _result(self) -> RecordResult:
        w, m = self.writer.counters, self.monitor
        fails = {t.cfg.name: list(t.counters.events) for t in self.cameras if t.counters.events}
        return RecordResult(
            files=list(w.files), packets=w.packets, position_packets=w.position_packets, images=dict(w.images),
            kernel_drops=self.data_rx.counters.kernel_drops + self.pos_rx.counters.kernel_drops,
            lost_by_gaps=w.lost_by_gaps, invalid=w.invalid, invalid_stored=w.invalid_stored,
            wrong_size=m.wrong_size, foreign=m.foreign,
            foreign_message=foreign_message(m.lidar, m.position, m.sensor_ip) if m.foreign else "",
            camera_failures=fails, stop_reason=self.stop.reason, problems=list(self.problems),
            live_view=self.live.summary() if self.live is not None else "")
