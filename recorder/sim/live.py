"""Live mode: the simulated LiDAR's packets sent over UDP at the sensor's own rate, to one host only.

The packets are the very bytes `simulate` writes for the same scenario, duration, seed, model and return
mode (both take them from `record.lidar_window`); each leaves when its simulated receive stamp comes due on
this machine's clock, so a Puck Hi-Res at 10 Hz arrives at ~754 packets/s (twice that in dual-return mode).
Producer processes simulate a few windows ahead of the sender, so ray casting never delays a packet (two in
dual-return mode, whose windows take about as long to simulate as to send). Cameras are not sent:
a recorder given `testpattern:` cameras records a test pattern for each. The simulated rig makes no position
packets, so only data packets are sent (to `port`).
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .record import lidar_setup, lidar_window, window_bounds


@dataclass
class LiveResult:
    host: str
    port: int
    packets: int
    seconds: float  # first to last send
    rate: float  # packets per second over that span


def resolve_host(host: str) -> str:
    """The one IPv4 address `host` names; live mode sends nowhere else."""
    try:
        infos = socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as err:
        raise ValueError(f"cannot resolve host {host!r}: {err.strerror}") from None
    return str(infos[0][4][0])


def _produce(conn, scenario: str, duration: float | None, seed: int, lidar: str, dual: bool, part: int,
             parts: int, profile: str = "ideal") -> None:
    """A producer process: the packets and receive stamps of windows part, part + parts, … down the pipe,
    then None (a window's bytes depend only on its index, so the split never changes them)."""
    try:
        traj, _scene, _truth, lidar_sim = lidar_setup(scenario, duration, seed, lidar, dual,
                                                      profile=profile)
        for win, (w0, w1) in enumerate(window_bounds(traj)):
            if win % parts == part:
                lp = lidar_window(lidar_sim, traj, win, w0, w1)
                conn.send((lp.packets, lp.stamps_ns))
        conn.send(None)
    except (BrokenPipeError, OSError):
        return
    except BaseException as err:  # handed to the sender, which raises it
        conn.send(err)
    finally:
        conn.close()


def send_live(host: str = "127.0.0.1", port: int = 2368, scenario: str = "eval", duration: float | None = None,
              seed: int = 0, lidar: str = "puck-hires", dual: bool = False, stop: threading.Event | None = None,
              progress: Callable[[int, float], None] | None = None, profile: str = "ideal") -> LiveResult:
    """Send the recording's packets to (host, port) over UDP in real time; returns what was sent."""
    if not 1 <= int(port) <= 65535:
        raise ValueError(f"port must be in 1..65535, got {port}")
    address = (resolve_host(host), int(port))
    stop = stop or threading.Event()
    # a short queue: the producer blocks when it is 0.3 s ahead, so it never holds the CPUs while packets are due
    windows: queue.Queue[tuple[np.ndarray, np.ndarray] | BaseException | None] = queue.Queue(3)
    ctx = mp.get_context("spawn")
    parts = 2 if dual else 1  # a dual-return window takes about as long to simulate as to send
    pipes, producers = [], []
    for part in range(parts):
        parent, child = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_produce, args=(child, scenario, duration, seed, lidar, dual, part, parts, profile),
                           name=f"sim-live-producer-{part}", daemon=True)
        proc.start()
        child.close()
        pipes.append(parent)
        producers.append(proc)

    def hand_over(item: tuple[np.ndarray, np.ndarray] | BaseException | None) -> None:
        while not stop.is_set():
            try:
                windows.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    primed = threading.Event()  # the sender starts once the queue is full (every producer is running)

    def receive() -> None:  # moves the producers' windows to the sender in order, keeping them a little ahead
        try:
            win = 0
            while (item := pipes[win % parts].recv()) is not None:
                hand_over(item)
                if isinstance(item, BaseException):
                    return
                win += 1
                if win >= windows.maxsize:
                    primed.set()
        except (EOFError, OSError) as err:
            if not stop.is_set():
                hand_over(RuntimeError(f"the live packet producer stopped: {err!r}"))
            return
        finally:
            primed.set()
        hand_over(None)

    reader = threading.Thread(target=receive, name="sim-live-reader", daemon=True)
    reader.start()
    while not primed.wait(0.1) and not stop.is_set():
        pass
    sent = 0
    first_ns: int | None = None
    clock0 = first_send = last_send = 0.0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            while not stop.is_set():
                try:
                    lp = windows.get(timeout=0.1)
                except queue.Empty:
                    continue
                if lp is None:
                    break
                if isinstance(lp, BaseException):
                    raise lp
                packets, stamps = lp
                for pkt, stamp in zip(packets, stamps):
                    if first_ns is None:
                        first_ns, clock0 = int(stamp), time.perf_counter()
                    due = clock0 + (int(stamp) - first_ns) * 1e-9
                    wait = due - time.perf_counter()
                    if wait > 0:
                        time.sleep(wait)
                    if stop.is_set():
                        break
                    sock.sendto(np.ascontiguousarray(pkt).data, address)
                    last_send = time.perf_counter()
                    if sent == 0:
                        first_send = last_send
                    sent += 1
                if progress is not None and first_ns is not None:
                    progress(sent, last_send - clock0)
        finally:
            stop.set()
            for proc, pipe in zip(producers, pipes):
                if proc.is_alive():
                    proc.terminate()
                proc.join(timeout=5)
                pipe.close()
    span = last_send - first_send
    return LiveResult(address[0], address[1], sent, span, (sent - 1) / span if sent > 1 and span > 0 else 0.0)
