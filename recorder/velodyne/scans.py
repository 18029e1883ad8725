"""Packets → rotations (scans).

A scan is cut at packet granularity, as the ROS driver and velodyne-decoder do: a packet belongs to the
scan during which its last block was fired. With `cut_angle=None` a scan ends when the azimuth has come
back round to where the scan's first packet was; with a cut angle (degrees) it ends when the azimuth
passes that angle. A gap longer than `max_duration` (lost packets, a pause) also ends a scan.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from .decode import DEFAULT_MAX_RANGE, DEFAULT_MIN_RANGE, DecodedPoints, decode_packets, sensor_time_s
from .models import SensorModel
from .packet import AZIMUTH_UNITS, PacketProblems, last_block_azimuth, view_packets

MAX_SCAN_DURATION = 0.3  # s: a rotation at the slowest rate (5 Hz) takes 0.2 s


@dataclass
class Scan:
    """One full rotation in the LiDAR frame (x forward, y left, z up, metres)."""

    index: int
    stamp: float  # time of the scan's last packet (s, host or sensor clock as decoded), the ROS convention
    xyz: np.ndarray  # (N, 3) float32
    intensity: np.ndarray  # (N,) uint8
    ring: np.ndarray  # (N,) uint16, 0 = lowest beam
    laser: np.ndarray  # (N,) uint8
    azimuth: np.ndarray  # (N,) uint16, 0.01°
    time: np.ndarray  # (N,) float64 absolute seconds per point
    return_type: np.ndarray  # (N,) uint8 bits: 1 strongest, 2 last, 4 second strongest
    packet_count: int

    def __len__(self) -> int:
        return len(self.time)

    @classmethod
    def from_points(cls, index: int, stamp: float, points: DecodedPoints, packet_count: int) -> Scan:
        return cls(
            index=index, stamp=stamp, xyz=points.xyz, intensity=points.intensity, ring=points.ring,
            laser=points.laser, azimuth=points.azimuth, time=points.time, return_type=points.return_type,
            packet_count=packet_count,
        )


class ScanCutter:
    """The cut decision, packet by packet (a few integer operations each; the points are never looped)."""

    def __init__(self, cut_angle: float | None = None, max_duration: float = MAX_SCAN_DURATION):
        self.cut = -1 if cut_angle is None or cut_angle < 0 else int(np.floor(cut_angle * 100 + 0.5)) % AZIMUTH_UNITS
        self.max_duration = max_duration
        self._initial = self.cut
        self._coverage = 0
        self._first_stamp: float | None = None
        self._last_azimuth = -1
        self.pending = 0  # packets in the open scan

    def _reset(self) -> None:
        self._initial = self._last_azimuth if self.cut < 0 else self.cut
        if self.pending == 0 and self.cut < 0:
            self._initial = -1
        self._coverage = 0
        self._first_stamp = None
        self.pending = 0

    def push(self, azimuth: int, stamp: float) -> str:
        """'' (packet joins the scan), 'end' (joins and ends it) or 'before' (scan ended before it)."""
        if self._first_stamp is not None and stamp - self._first_stamp > self.max_duration:
            self._reset()
            self.push(azimuth, stamp)
            return "before"
        if self._initial < 0:
            self._initial = azimuth
        if self._first_stamp is None:
            self._first_stamp = stamp
        self.pending += 1
        self._last_azimuth = azimuth
        coverage = (azimuth - self._initial + AZIMUTH_UNITS) % AZIMUTH_UNITS
        complete = self._coverage > AZIMUTH_UNITS // 2 and self._coverage > coverage
        self._coverage = coverage
        if complete:
            self._reset()
            return "end"
        return ""


class ScanAssembler:
    """Streaming packets → scans, for the recorder's live view and for replaying long recordings.

    Each batch is decoded in one call (cut into cache-sized chunks on threads), then split at the
    packets where scans end.
    """

    def __init__(
        self, model: SensorModel, cut_angle: float | None = None, *, time_source: str = "host",
        min_range: float = DEFAULT_MIN_RANGE, max_range: float = DEFAULT_MAX_RANGE,
        max_duration: float = MAX_SCAN_DURATION, workers: int | None = None,
    ):
        self.model = model
        self.time_source = time_source
        self.decode_kw = dict(time_source=time_source, min_range=min_range, max_range=max_range, workers=workers)
        self.cutter = ScanCutter(cut_angle, max_duration)
        self.problems = PacketProblems()
        self._pending: list[DecodedPoints] = []
        self._pending_packets = 0
        self._last_stamp = 0.0
        self._seen = 0
        self._next_index = 0

    def add(self, raw: np.ndarray, stamps_s: np.ndarray) -> list[Scan]:
        """Feed (N, 1206) packets with receive stamps; returns the scans they completed."""
        raw = np.asarray(raw, dtype=np.uint8)
        stamps_s = np.asarray(stamps_s, dtype=np.float64)
        if len(raw) == 0:
            return []
        packets = view_packets(raw)
        ok_az = packets["blocks"]["azimuth"].max(axis=1) <= AZIMUTH_UNITS
        azimuth = np.where(ok_az, last_block_azimuth(packets), -1)
        cuts = []
        for i, (az, t) in enumerate(zip(azimuth.tolist(), stamps_s.tolist())):
            if az < 0:
                continue  # corrupt packet: the decoder reports it; it must not move the cut
            decision = self.cutter.push(az, t)
            if decision == "end":
                cuts.append(i + 1)
            elif decision == "before":
                cuts.append(i)
        points, problems = decode_packets(raw, self.model, stamps_s, **self.decode_kw)
        self.problems.extend(problems, offset=self._seen)
        self._seen += len(raw)
        packet_times = stamps_s
        if self.time_source == "sensor":
            packet_times = sensor_time_s(packets["timestamp"], stamps_s)
        bounds = np.searchsorted(points.packet, cuts)
        scans, start, first = [], 0, 0
        for cut, bound in zip(cuts, bounds.tolist()):
            self._pending.append(points.select(slice(start, bound)))
            self._pending_packets += cut - first
            if cut > 0:
                self._last_stamp = float(packet_times[cut - 1])
            scan = self._emit()
            if scan is not None:
                scans.append(scan)
            start, first = bound, cut
        self._pending.append(points.select(slice(start, None)))
        self._pending_packets += len(raw) - first
        self._last_stamp = float(packet_times[-1])
        return scans

    def finish(self) -> list[Scan]:
        """The last, usually partial, scan."""
        scan = self._emit()
        return [scan] if scan is not None else []

    def _emit(self) -> Scan | None:
        if self._pending_packets == 0:
            self._pending = []
            return None
        parts = [p for p in self._pending if len(p)]
        points = parts[0] if len(parts) == 1 else DecodedPoints.concatenate(parts)  # [] → empty
        scan = Scan.from_points(self._next_index, self._last_stamp, points, self._pending_packets)
        self._pending, self._pending_packets = [], 0
        self._next_index += 1
        return scan


def assemble_scans(
    raw: np.ndarray, stamps_s: np.ndarray, model: SensorModel, cut_angle: float | None = None, **kw,
) -> Iterator[Scan]:
    """Every scan of a packet sequence, the last partial one included."""
    assembler = ScanAssembler(model, cut_angle, **kw)
    step = 8192
    for start in range(0, len(raw), step):
        yield from assembler.add(raw[start:start + step], stamps_s[start:start + step])
    yield from assembler.finish()
