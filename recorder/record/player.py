"""Send recorded Velodyne packets over UDP with their original timing, like VeloView's packet player.

Feeds the recorder or any Velodyne driver from a pcap/pcapng capture or a litmap recording. It only
ever sends to the host it is given (127.0.0.1 by default), never to a broadcast address.
"""

from __future__ import annotations

import heapq
import socket
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from recorder.imports import ImportReport
from recorder.imports.pcap import iter_udp
from recorder.recording import MAGIC as MCAP_MAGIC
from recorder.recording import RecordingReader
from recorder.velodyne.packet import PACKET_SIZE, POSITION_PACKET_SIZE

DATA, POSITION = 0, 1


@dataclass
class PlayResult:
    data_packets: int = 0
    position_packets: int = 0
    skipped: int = 0  # UDP payloads that are neither data nor position packets
    seconds: float = 0.0
    span_s: float = 0.0  # recorded time span that was played
    problems: list[str] | None = None


def _mcap_packets(path: Path, problems: list[str]) -> Iterator[tuple[int, int, bytes]]:
    # two readers: each iterates its own file handle, so the two topics can be merged by time
    with RecordingReader(path) as scans, RecordingReader(path) as positions:
        def data() -> Iterator[tuple[int, int, bytes]]:
            for packets, stamps, _log in scans.velodyne_messages():
                for i in range(len(stamps)):
                    yield int(stamps[i]), DATA, packets[i].tobytes()

        position = ((stamp, POSITION, raw) for raw, stamp in positions.position_packets())
        yield from heapq.merge(data(), position, key=lambda t: t[0])
        if scans.problem:
            problems.append(scans.problem)


def _pcap_packets(path: Path, report: ImportReport) -> Iterator[tuple[int, int, bytes]]:
    for pkt in iter_udp(path, report):
        size = len(pkt.payload)
        if size == PACKET_SIZE:
            yield pkt.stamp_ns, DATA, bytes(pkt.payload)
        elif size == POSITION_PACKET_SIZE:
            yield pkt.stamp_ns, POSITION, bytes(pkt.payload)
        else:
            report.ignore("other UDP payloads")


def recorded_packets(path: Path, problems: list[str]) -> Iterator[tuple[int, int, bytes]]:
    """(stamp ns, DATA|POSITION, payload) in recorded order, from a recording or a capture."""
    with open(path, "rb") as f:
        head = f.read(8)
    if head == MCAP_MAGIC:
        yield from _mcap_packets(path, problems)
        return
    report = ImportReport(str(path), "")
    yield from _pcap_packets(path, report)
    problems.extend(report.problems)


def play(
    path: str | Path,
    *,
    host: str = "127.0.0.1",
    port: int = 2368,
    position_port: int = 8308,
    rate: float | None = 1.0,
    progress: Callable[[int], None] | None = None,
) -> PlayResult:
    """Send every packet; ``rate`` scales the recorded timing (2.0 = twice as fast), None = no pacing."""
    if rate is not None and rate <= 0:
        raise ValueError(f"--rate must be positive or 'max', got {rate}")
    path = Path(path)
    result = PlayResult(problems=[])
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
    dest = {DATA: (host, port), POSITION: (host, position_port)}
    wall0 = time.perf_counter()
    t0 = t_last = None
    try:
        for stamp, kind, payload in recorded_packets(path, result.problems):
            if t0 is None:
                t0 = stamp
            t_last = stamp
            if rate is not None:
                delay = wall0 + (stamp - t0) * 1e-9 / rate - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            sock.sendto(payload, dest[kind])
            if kind == DATA:
                result.data_packets += 1
                if progress and result.data_packets % 1000 == 0:
                    progress(1000)
            else:
                result.position_packets += 1
    finally:
        sock.close()
    result.seconds = time.perf_counter() - wall0
    result.span_s = 0.0 if t0 is None else (t_last - t0) * 1e-9
    return result
