"""UDP receive threads for Velodyne data and position packets.

A receive thread does the least possible work per packet (receive, stamp, enqueue) so the kernel queue
never overflows while the writer compresses. The receive stamp is the kernel's (SO_TIMESTAMPNS) where
Linux gives one, so a thread waiting for the GIL does not skew it, and the kernel's own drop counter
(SO_RXQ_OVFL) tells packets lost before they ever reached us.
"""

from __future__ import annotations

import errno
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

# Linux values; Python's socket module does not export them on every version.
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
_LINUX = sys.platform.startswith("linux")
_CMSG_SPACE = socket.CMSG_SPACE(16) + socket.CMSG_SPACE(4) if _LINUX else 0
DEFAULT_RCVBUF = 64 << 20
MAX_FOREIGN_SOURCES = 8  # addresses remembered per socket, so a spoofing flood cannot grow memory
DRAIN_S = 0.5  # the longest a receiver reads on after the stop (what the socket held then)


class RecorderError(OSError):
    """The recorder cannot start or go on (port in use, bad address, unwritable folder, disk full); one line.

    An OSError because each of these is the operating system refusing a resource, which the CLI reports
    as a user error in one line.
    """


@dataclass
class UdpCounters:
    """Per-socket counts, written by one receive thread and read by the status and diagnostics."""

    received: int = 0
    bytes: int = 0
    foreign: int = 0  # from an address other than the sensor's: counted and ignored
    foreign_sources: dict[str, int] = field(default_factory=dict)  # who sent them (the first few addresses)
    wrong_size: int = 0
    kernel_drops: int = 0  # receive-queue overflows reported by the kernel (SO_RXQ_OVFL)
    errors: int = 0
    last_error: str = ""
    rcvbuf: int = 0


def open_udp_socket(bind: str, port: int, rcvbuf: int = DEFAULT_RCVBUF) -> tuple[socket.socket, int]:
    """Bound socket and its granted receive buffer; raises RecorderError naming the address on failure."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for opt in (_SO_RCVBUFFORCE, socket.SO_RCVBUF):  # FORCE passes rmem_max when we may (CAP_NET_ADMIN)
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, rcvbuf)
            break
        except OSError:
            continue
    if _LINUX:
        for opt in (_SO_TIMESTAMPNS, _SO_RXQ_OVFL):
            try:
                sock.setsockopt(socket.SOL_SOCKET, opt, 1)
            except OSError:
                pass
    try:
        sock.bind((bind, port))
    except OSError as err:
        sock.close()
        if err.errno == errno.EADDRINUSE:
            raise RecorderError(f"UDP port {port} on {bind} is already in use (another recorder or driver?)") from None
        if err.errno == errno.EADDRNOTAVAIL:
            raise RecorderError(f"cannot bind {bind}:{port}: no interface has address {bind}") from None
        if err.errno == errno.EACCES:
            raise RecorderError(f"cannot bind {bind}:{port}: permission denied") from None
        raise RecorderError(f"cannot bind UDP {bind}:{port}: {err.strerror or err}") from None
    sock.settimeout(0.2)
    granted = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    return sock, granted


def _parse_cmsgs(ancdata: list[tuple[int, int, bytes]], counters: UdpCounters) -> int | None:
    stamp = None
    for level, kind, data in ancdata:
        if level != socket.SOL_SOCKET:
            continue
        if kind == _SO_TIMESTAMPNS and len(data) >= 16:
            sec, nsec = struct.unpack_from("@qq", data)
            stamp = sec * 1_000_000_000 + nsec
        elif kind == _SO_RXQ_OVFL and len(data) >= 4:
            counters.kernel_drops = struct.unpack_from("@I", data)[0]  # cumulative since the socket opened
    return stamp


class UdpReceiver(threading.Thread):
    """Receives one port; hands ``(stamp_ns, payload)`` of each accepted packet to ``sink``."""

    def __init__(
        self,
        name: str,
        sock: socket.socket,
        sink: Callable[[int, bytes], None],
        *,
        packet_size: int,
        sensor_ip: str | None,
        stop: threading.Event,
        counters: UdpCounters | None = None,
    ) -> None:
        super().__init__(name=f"udp-{name}", daemon=True)
        self.sock, self.sink, self.packet_size, self.sensor_ip, self.stop_event = (
            sock, sink, packet_size, sensor_ip, stop)
        self.counters = counters or UdpCounters()
        self.counters.rcvbuf = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)

    def run(self) -> None:
        sock = self.sock
        bufsize = max(2048, self.packet_size + 64)
        while not self.stop_event.is_set():
            try:
                self._take(*self._receive(bufsize))
            except TimeoutError:
                continue
            except OSError as err:  # a socket error must not end the recording: count, back off, go on
                self._error(str(err))
                time.sleep(0.05)
        self._drain(bufsize)
        sock.close()

    def _receive(self, bufsize: int) -> tuple[bytes, int | None, tuple]:
        if _LINUX:
            data, anc, _flags, addr = self.sock.recvmsg(bufsize, _CMSG_SPACE)
            return data, _parse_cmsgs(anc, self.counters) if anc else None, addr
        data, addr = self.sock.recvfrom(bufsize)
        return data, None, addr

    def _drain(self, bufsize: int) -> None:
        """What the kernel already holds when the recording stops is part of it (a receiver behind by a few
        hundred ms lost the stream's end): read until the socket is empty, at most a full buffer's worth
        and for at most `DRAIN_S`, so a sender that goes on cannot hold the stop up (the session waits 2 s
        for this thread before it closes the file)."""
        self.sock.settimeout(0.0)
        deadline = time.monotonic() + DRAIN_S
        for _ in range(self.counters.rcvbuf // self.packet_size + 16):
            if time.monotonic() > deadline:
                return
            try:
                self._take(*self._receive(bufsize))
            except (BlockingIOError, InterruptedError):
                return
            except OSError as err:
                self._error(str(err))
                return

    def _error(self, what: str) -> None:
        self.counters.errors += 1
        self.counters.last_error = what

    def _take(self, data: bytes, stamp: int | None, addr: tuple) -> None:
        c = self.counters
        if stamp is None:
            stamp = time.time_ns()
        if self.sensor_ip is not None and addr[0] != self.sensor_ip:
            c.foreign += 1
            sources = c.foreign_sources
            if addr[0] in sources or len(sources) < MAX_FOREIGN_SOURCES:
                sources[addr[0]] = sources.get(addr[0], 0) + 1
            return
        if len(data) != self.packet_size:
            c.wrong_size += 1
            return
        c.received += 1
        c.bytes += len(data)
        try:
            self.sink(stamp, data)
        except Exception as err:  # noqa: BLE001 - reported, the thread keeps receiving
            self._error(f"{type(err).__name__}: {err}")
