"""Live mode over a real UDP socket on 127.0.0.1: paced, and the offline recording's bytes."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
from click.testing import CliRunner

from recorder.recording import RecordingReader
from recorder.sim.command import sim
from recorder.sim.live import send_live


class _Receiver:
    """Collects every datagram arriving on a fresh 127.0.0.1 port, with its arrival time."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.packets: list[tuple[float, bytes]] = []
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.done.is_set():
            try:
                data = self.sock.recv(2048)
            except TimeoutError:
                continue
            self.packets.append((time.perf_counter(), data))

    def close(self, drain_s: float = 0.5) -> list[tuple[float, bytes]]:
        time.sleep(drain_s)
        self.done.set()
        self.thread.join()
        self.sock.close()
        return self.packets


def _spread_over(arrival: np.ndarray, seconds: float) -> None:
    """Paced, not blasted: the packets took (at least nearly) the recording's own duration to arrive. Machine
    load can only stretch this, so the check holds on a busy CI; the rate itself is `litmap bench live`."""
    assert arrival[-1] - arrival[0] > 0.9 * seconds, arrival[-1] - arrival[0]


def _offline_packets(path) -> list[bytes]:
    with RecordingReader(path) as r:
        return [p.tobytes() for packets, _s, _ in r.velodyne_messages() for p in packets]


def test_live_packets_arrive_at_the_real_rate_byte_identical(light):
    """`light` is the offline eval recording for seed 3, 1 s (its cameras do not change the LiDAR's bytes)."""
    rx = _Receiver()
    res = send_live("127.0.0.1", rx.port, "eval", duration=1.0, seed=3)
    got = rx.close()
    expected = _offline_packets(light.mcap)
    assert res.host == "127.0.0.1" and res.packets == len(expected) == light.packets
    assert [d for _, d in got] == expected
    _spread_over(np.array([t for t, _ in got]), 1.0)


def test_live_command_dual_return(dual_lidar):
    rx = _Receiver()
    out = CliRunner().invoke(sim, ["--live", "--port", str(rx.port), "--host", "127.0.0.1", "--scenario", "walk",
                                   "--duration", "0.5", "--seed", "2", "--dual"])
    got = rx.close()
    assert out.exit_code == 0, out.output
    assert f"to 127.0.0.1:{rx.port}" in out.output
    assert [d for _, d in got] == _offline_packets(dual_lidar.mcap)  # walk, 0.5 s, seed 2, dual
    assert all(d[1204] == 0x39 for _, d in got)  # dual-return mode byte
    _spread_over(np.array([t for t, _ in got]), 0.5)


def test_live_refuses_an_unresolvable_host():
    out = CliRunner().invoke(sim, ["--live", "--host", "no-such-host.invalid", "--duration", "0.2"])
    assert out.exit_code == 2 and "cannot resolve host" in out.output
