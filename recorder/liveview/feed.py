"""The recorder's end of the live view: preview copies into a bounded queue, one thread into a pipe.

The capture threads only call `lidar`, `image`, `stats` and `diagnostics`, which take a reference to
buffers the recorder already holds and `put_nowait` it: when the queue is full (the view, the browser
or the network is slow) the preview item is dropped and counted, and the caller goes on at once. One
sender thread writes the queue into the view process's stdin; if that process dies, the sender stops
and the recording goes on. Imports nothing but the standard library: the view process (`python -m
recorder.liveview`) is the one that loads rerun and the decoder.
"""

from __future__ import annotations

import collections
import errno
import os
import queue
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

from .protocol import (
    DIAGNOSTICS,
    IMAGE,
    PACKETS,
    READY,
    SCAN_EVERY_S,
    SCAN_WINDOW_S,
    STATS,
    THUMBNAIL_EVERY_S,
    write_frame,
)

MAX_QUEUED = 12  # items waiting for the pipe (a packet window is ~1.3 MB at 3016 packets/s, a frame ~0.1 MB)
CLOSE_TIMEOUT_S = 3.0
_PACKAGE_ROOT = Path(__file__).resolve().parents[2]


class LiveViewError(OSError):
    """The live view cannot start as asked (a port in use, a bad port); one line, before recording."""


@dataclass(frozen=True)
class LiveViewOptions:
    bind: str = "127.0.0.1"
    port: int = 9090  # the web viewer; its gRPC stream is on port + 1

    @property
    def grpc_port(self) -> int:
        return self.port + 1


def grpc_url(host: str, port: int) -> str:
    return f"rerun+http://{host}:{port}/proxy"


def page_url(opts: LiveViewOptions, host: str | None = None) -> str:
    """The address to open: the web viewer, told where its data stream is (the page alone opens empty)."""
    host = host or ("ADDRESS" if opts.bind == "0.0.0.0" else opts.bind)
    return f"http://{host}:{opts.port}/?url={quote(grpc_url(host, opts.grpc_port), safe='')}"


def check_ports(opts: LiveViewOptions) -> None:
    """Refuse, before recording starts, a live view whose TCP ports are taken or out of range."""
    if opts.grpc_port > 65535:
        raise LiveViewError(f"--live-port {opts.port}: the live view also needs port {opts.grpc_port} for its "
                            "gRPC stream; choose a port below 65535")
    for port in (opts.port, opts.grpc_port):
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the servers themselves bind
        try:
            sock.bind((opts.bind, port))
            sock.listen(1)
        except OSError as err:
            what = "is already in use" if err.errno == errno.EADDRINUSE else f"cannot be bound: {err.strerror or err}"
            raise LiveViewError(f"live view: TCP port {port} on {opts.bind} {what}") from None
        finally:
            sock.close()


class LiveFeed:
    """Starts the live-view process and feeds it; `state` is starting, on or stopped (and `why`)."""

    def __init__(self, opts: LiveViewOptions, model: str, cameras: list[str]) -> None:
        self.opts, self.model, self.cameras = opts, model, cameras
        self.q: queue.Queue = queue.Queue(MAX_QUEUED)
        self.state = "starting"
        self.why = ""
        self.sent = 0  # frames written to the view
        self.dropped = 0  # preview items dropped because the queue was full (the view was busy)
        self.bytes_sent = 0
        self.output: collections.deque[str] = collections.deque(maxlen=8)  # the view's last lines
        self.proc: subprocess.Popen | None = None
        self._closing = threading.Event()
        self._alerts: collections.deque[str] = collections.deque()  # appended by the output thread too
        self._alerted = False
        self._window: tuple[list, list, int, int] | None = None  # stamps, packets, first stamp, count
        self._last_window = -(1 << 62)
        self._last_thumb: dict[str, float] = {}

    # ---------------------------------------------------------------- process
    def start(self, cmd: list[str] | None = None) -> None:
        """Starts the view process (`cmd`: another reader of the frames, for the benchmark)."""
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_PACKAGE_ROOT), env.get("PYTHONPATH", "")) if p)
        cmd = cmd or [sys.executable, "-m", "recorder.liveview", "--bind", self.opts.bind, "--port",
                      str(self.opts.port), "--grpc-port", str(self.opts.grpc_port), "--model", self.model,
                      "--parent-pid", str(os.getpid()), *(f"--camera={c}" for c in self.cameras)]
        # its own session: a Ctrl-C at the terminal is the recorder's to handle, and it stops the view itself
        try:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                         bufsize=0, env=env, start_new_session=True)
        except OSError as err:  # the recording starts all the same
            self._stop(f"it could not start ({err.strerror or err})")
            return
        threading.Thread(target=self._send, name="live-view-sender", daemon=True).start()
        threading.Thread(target=self._read_output, name="live-view-output", daemon=True).start()

    def _read_output(self) -> None:
        for raw in self.proc.stdout:
            line = raw.decode(errors="replace").rstrip()
            if line.startswith(READY):
                if self.state == "starting":
                    self.state = "on"
                    self._alerts.append(f"litmap: note: live view on {page_url(self.opts)}")
            elif line:
                self.output.append(line)

    def _send(self) -> None:
        fd = self.proc.stdin.fileno()
        while True:
            try:
                item = self.q.get(timeout=0.2)
            except queue.Empty:
                if self._closing.is_set():
                    break
                continue
            try:
                self.bytes_sent += write_frame(fd, *item)
                self.sent += 1
            except OSError as err:  # the view is gone: stop feeding it, drop what is queued
                self._stop(f"its pipe closed ({err.strerror or err})")
                break
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        while True:  # free what was queued
            try:
                self.q.get_nowait()
            except queue.Empty:
                break

    def _stop(self, why: str) -> None:
        if self.state != "stopped":
            self.state, self.why = "stopped", why

    def poll(self) -> list[str]:
        """Checks the process (once a second, from the status loop); returns the console lines to say once."""
        code = self.proc.poll() if self.proc is not None else None
        if not self._closing.is_set() and not self._alerted:
            if code is not None:  # its exit says more than the broken pipe the sender may have met first
                self.state, self.why = "stopped", exit_reason(code, self.output)
            if self.state == "stopped":
                self._alerted = True
                self._alerts.append(f"litmap: warning: live view stopped: {self.why}; recording goes on without it")
        alerts = []
        while self._alerts:
            alerts.append(self._alerts.popleft())
        return alerts

    def close(self) -> None:
        """Stops the view: its stdin closes, it finishes; killed if it does not within a few seconds."""
        self._closing.set()
        if self.proc is None:
            return
        try:
            self.proc.wait(timeout=CLOSE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()

    def summary(self) -> str:
        if self.state == "stopped":
            return f"stopped during the recording: {self.why} ({self.sent} updates sent before)"
        return f"{self.sent} updates sent ({self.bytes_sent / 1e6:.1f} MB), {self.dropped} dropped while it was busy"

    def status_word(self) -> str:
        return {"on": "ok", "starting": "starting"}.get(self.state, "STOPPED")

    # ---------------------------------------------------------------- preview items (never block)
    def _offer(self, kind: int, meta: dict | list, parts: tuple = ()) -> bool:
        if self.state != "on" or self._closing.is_set():  # nothing is held for a view not (yet) there
            return False
        try:
            self.q.put_nowait((kind, meta, parts))
            return True
        except queue.Full:
            self.dropped += 1
            return False

    def lidar(self, packets, stamps) -> None:  # noqa: ANN001 - numpy arrays (N, 1206) uint8 and (N,) int64 ns
        """A writer slice of valid packets: about once a second, SCAN_WINDOW_S of them go to the view."""
        if self.state != "on":
            self._window = None
            return
        first = int(stamps[0])
        if self._window is None:
            if first - self._last_window < SCAN_EVERY_S * 1e9:
                return
            self._window = ([], [], first, 0)
            self._last_window = first
        st, pk, start, n = self._window
        st.append(stamps)
        pk.append(packets)
        n += len(stamps)
        self._window = (st, pk, start, n)
        if int(stamps[-1]) - start >= SCAN_WINDOW_S * 1e9:
            self._window = None
            self._offer(PACKETS, {"n": n}, (*st, *pk))

    def image(self, camera: str, jpeg: bytes, stamp_ns: int) -> None:
        """A camera frame as recorded: one a second per camera goes to the view."""
        now = time.monotonic()
        if now - self._last_thumb.get(camera, -1e9) < THUMBNAIL_EVERY_S:
            return
        self._last_thumb[camera] = now
        self._offer(IMAGE, {"camera": camera, "stamp_ns": stamp_ns}, (jpeg,))

    def stats(self, values: dict) -> None:
        self._offer(STATS, values)

    def diagnostics(self, stamp_ns: int, statuses: list) -> None:
        """DiagnosticStatus objects: (name, level, message) is all the text log shows."""
        self._offer(DIAGNOSTICS, {"stamp_ns": stamp_ns,
                                  "status": [[s.name, int(s.level), s.message] for s in statuses]})


def exit_reason(code: int, output: collections.deque | list) -> str:
    """Why the view process ended, in words: `killed by SIGKILL`, or its exit code and last line."""
    if code < 0:
        import signal

        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    last = f": {output[-1]}" if output else ""
    return f"exited with code {code}{last}"
