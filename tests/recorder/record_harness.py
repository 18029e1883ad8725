"""Helpers for the recorder tests: free loopback ports, rig files, the recorder as a subprocess, senders.

The recorder runs in its own process exactly as on the field computer, fed over real UDP sockets on
127.0.0.1, so the tests exercise the kernel path, signals and kill -9 for real.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from litmap_cli import ROOT

from calib.rig import rig_from_dict, save_rig
from recorder.recording import RecordingReader


def free_udp_ports(n: int) -> list[int]:
    socks = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def rig_file(path: Path, data_port: int, position_port: int, cameras: list[dict] | None = None,
             model: str = "Puck Hi-Res") -> Path:
    """A rig file for the loopback tests, validated and written by calib.rig like any other."""
    rig = {"lidar": {"model": model, "data_port": data_port, "position_port": position_port,
                     "bind_address": "127.0.0.1"},
           "cameras": cameras or []}
    return save_rig(rig_from_dict(rig, str(path)), path)


class RecorderProcess:
    """`litmap record` in a subprocess; ``wait_ready`` returns once its sockets are bound."""

    def __init__(self, rig: Path, out: Path, *args: object) -> None:
        self.out = out
        self.err_path = out.parent / f"{out.name}.stderr"
        self._err = open(self.err_path, "w")  # noqa: SIM115 - closed in finish()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "replay.cli", "record", "--rig", str(rig), "--out", str(out),
             "--status-every", "1", *map(str, args)],
            stdout=subprocess.PIPE, stderr=self._err, text=True, cwd=ROOT)
        self.stdout = ""

    @property
    def stderr(self) -> str:
        return self.err_path.read_text()

    def wait_ready(self, timeout: float = 20.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if "litmap: recording to" in self.stderr:
                return
            if self.proc.poll() is not None:
                raise AssertionError(f"recorder exited early ({self.proc.returncode}): {self.stderr}")
            time.sleep(0.05)
        raise AssertionError(f"recorder not ready after {timeout} s: {self.stderr}")

    def stop(self, sig: int = signal.SIGINT, timeout: float = 30.0) -> int:
        self.proc.send_signal(sig)
        return self.finish(timeout)

    def finish(self, timeout: float = 30.0) -> int:
        try:
            self.stdout, _ = self.proc.communicate(timeout=timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
            self._err.close()
        return self.proc.returncode

    def kill9(self) -> None:
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait()
        self._err.close()


class PacedSender:
    """Sends packets at a fixed rate from this process; ``sent`` counts what has left the socket."""

    def __init__(self, port: int, position_port: int | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.port, self.position_port = port, position_port
        self.sent = 0
        self.positions_sent = 0

    def send(self, packets: np.ndarray, rate_hz: float, stop_after_s: float | None = None,
             position: bytes | None = None, position_every: int = 75) -> None:
        t0 = time.perf_counter()
        for i, pkt in enumerate(packets):
            target = t0 + i / rate_hz
            if stop_after_s is not None and target - t0 >= stop_after_s:
                return
            delay = target - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            self.sock.sendto(pkt.tobytes(), ("127.0.0.1", self.port))
            self.sent += 1
            if position is not None and self.position_port and i % position_every == 0:
                self.sock.sendto(position, ("127.0.0.1", self.position_port))
                self.positions_sent += 1

    def close(self) -> None:
        self.sock.close()


def recorded_files(out: Path) -> list[Path]:
    return sorted(out.glob("rec_*.mcap"))


def read_packets(files: list[Path]) -> tuple[np.ndarray, np.ndarray]:
    raws, stamps = [], []
    for f in files:
        with RecordingReader(f) as r:
            p, s = r.velodyne_packets()
            raws.append(p)
            stamps.append(s)
    return np.concatenate(raws), np.concatenate(stamps)


def topic_counts(files: list[Path]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for f in files:
        with RecordingReader(f) as r:
            for topic, t in r.summary().topics.items():
                counts[topic] = counts.get(topic, 0) + t.message_count
    return counts
