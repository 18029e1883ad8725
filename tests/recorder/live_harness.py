"""Helpers for the live-view tests: free TCP ports, the view's processes, a real Rerun client, its data.

The client is Rerun's own command-line viewer saving what it receives from the view's gRPC stream
(`rerun URL --save OUT.rrd`), read back with rerun's RRD reader: what any viewer would be sent.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import threading
import time
import warnings
from pathlib import Path

import numpy as np

from recorder.liveview.feed import grpc_url


def free_tcp_ports(host: str = "127.0.0.1") -> int:
    """A port p with p and p + 1 free on `host` (the view's web page and its gRPC stream)."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind((host, 0))
            port = s.getsockname()[1]
        if port >= 65535:
            continue
        try:
            with socket.socket() as s:
                s.bind((host, port + 1))
        except OSError:
            continue
        return port
    raise AssertionError("no two adjacent free TCP ports")


def children(pid: int) -> list[int]:
    """Direct children of a process (from every thread's /proc children list)."""
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue
    return sorted(set(out))


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def listening(port: int) -> list[str]:
    """Local addresses listening on TCP `port` (from /proc/net/tcp), e.g. ['127.0.0.1']."""
    out = []
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, _remote, state = line.split()[1:4]
        addr, hexport = local.split(":")
        if state == "0A" and int(hexport, 16) == port:
            out.append(socket.inet_ntoa(bytes.fromhex(addr)[::-1]))
    return out


def mapped_libraries(pid: int) -> str:
    return Path(f"/proc/{pid}/maps").read_text()


def rerun_exe() -> str:
    from recorder.liveview.__main__ import rerun_executable

    return str(rerun_executable())


class RerunClient:
    """`rerun rerun+http://HOST:PORT/proxy --save OUT`, a real viewer client that saves what it gets."""

    def __init__(self, host: str, grpc_port: int, out: Path) -> None:
        self.out = out
        own = free_tcp_ports()  # the CLI also serves on a port of its own: never the default 9876
        self.proc = subprocess.Popen([rerun_exe(), grpc_url(host, grpc_port), "--save", str(out), "--bind",
                                      "127.0.0.1", "--port", str(own)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def close(self) -> None:
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def read_rrd(path: Path) -> dict[str, list]:
    """Entity path → the record batches of its temporal chunks, plus 'blueprint' → the blueprint's paths."""
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a stream saved by a client has no footer
        reader = RrdReader(path)
        out: dict[str, list] = {}
        for chunk in reader.stream():
            if not chunk.is_static:
                out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
        blueprints = reader.blueprints()
        out["blueprint"] = [c.entity_path for c in reader.stream(store=blueprints[0])] if blueprints else []
    return out


def column(batches: list, name: str) -> list:
    """Every row's value of one column over an entity's batches."""
    return [row for b in batches if name in b.schema.names for row in b.column(name).to_pylist()]


def blobs(batches: list) -> list[bytes]:
    out = []
    for b in batches:
        for cell in b.column("EncodedImage:blob"):
            out.append(np.asarray(cell.values.flatten(), np.uint8).tobytes())
    return out


class LoopSender:
    """Sends the packets once, paced at `rate` per second, from a thread (stoppable); counts what it sent."""

    def __init__(self, port: int, packets: np.ndarray, rate: float) -> None:
        self.port, self.packets, self.rate = port, packets, rate
        self.sent = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            t0 = time.perf_counter()
            while not self.stop.is_set() and self.sent < len(self.packets):
                due = min(len(self.packets), int((time.perf_counter() - t0) * self.rate) + 1)
                while self.sent < due:
                    sock.sendto(self.packets[self.sent].tobytes(), ("127.0.0.1", self.port))
                    self.sent += 1
                time.sleep(0.002)

    def __enter__(self) -> LoopSender:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join()

    def wait(self) -> None:
        self.thread.join()


def wait_for(predicate, timeout: float, what: str, step: float = 0.1) -> None:  # noqa: ANN001
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")
