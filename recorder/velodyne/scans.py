"""Packets → rotations (scans).

A scan is cut at packet granularity, as the ROS driver and velodyne-decoder do: a packet belongs to the
scan during which its last block was fired. With `cut_angle=None` a scan ends when the azimuth has come
back round to where the scan's first packet was; with a cut angle (degrees) it ends when the azimuth
passes that angle. A gap longer than `max_duration` (lost packets, a pause) also ends a scan.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from calib.lidar_models import SensorModel
from calib.types import Scan

from .decode import (
    CHUNK_PACKETS,
    DEFAULT_MAX_RANGE,
    DEFAULT_MIN_RANGE,
    DecodedPoints,
    decode_packets,
    sensor_time_s,
)
from .packet import AZIMUTH_UNITS, PACKET_SIZE, PacketFields, PacketProblems, last_block_azimuth

MAX_SCAN_DURATION = 0.3  # s: a rotation at the slowest rate (5 Hz) takes 0.2 s


def scan_from_points(index: int, stamp: float, points: DecodedPoints, packet_count: int) -> Scan:
    """The Scan of one rotation's decoded points."""
    return Scan(index=index, stamp=stamp, xyz=points.xyz, intensity=points.intensity, ring=points.ring,
                laser=points.laser, azimuth=points.azimuth, time=points.time, return_type=points.return_type,
                packet_count=packet_count)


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

    def cuts(self, azimuth: list[int], stamps: list[float]) -> list[int]:
        """Indices where a new scan starts, for a batch (azimuth -1 marks a corrupt packet to skip)."""
        out = []
        push = self.push
        for i, (az, t) in enumerate(zip(azimuth, stamps)):
            if az < 0:
                continue  # corrupt packet: the decoder reports it; it must not move the cut
            decision = push(az, t)
            if decision:
                out.append(i + 1 if decision == "end" else i)
        return out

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

    Cuts are decided on the raw packets first; complete scans are then decoded in calls of a
    cache-sized working set. A scan still open at the end of a batch waits as raw packets, so decoded
    points are never copied or concatenated.
    """

    def __init__(
        self, model: SensorModel, cut_angle: float | None = None, *, time_source: str = "host",
        min_range: float = DEFAULT_MIN_RANGE, max_range: float = DEFAULT_MAX_RANGE,
        max_duration: float = MAX_SCAN_DURATION,
    ):
        self.model = model
        self.time_source = time_source
        self.decode_kw = dict(time_source=time_source, min_range=min_range, max_range=max_range)
        self.cutter = ScanCutter(cut_angle, max_duration)
        self.problems = PacketProblems()
        self._raw: list[np.ndarray] = []
        self._stamps: list[np.ndarray] = []
        self._seen = 0  # packets handed to the decoder so far, for problem positions
        self._next_index = 0

    def add(self, raw: np.ndarray, stamps_s: np.ndarray) -> list[Scan]:
        """Feed (N, 1206) packets with receive stamps; returns the scans they completed."""
        raw = np.asarray(raw, dtype=np.uint8)
        stamps_s = np.asarray(stamps_s, dtype=np.float64)
        if len(raw) == 0:
            return []
        fields = PacketFields(raw)
        ok_az = fields.azimuth.max(axis=1) <= AZIMUTH_UNITS
        azimuth = np.where(ok_az, last_block_azimuth(fields), -1)
        cuts = self.cutter.cuts(azimuth.tolist(), stamps_s.tolist())
        if not cuts:
            self._raw.append(raw)
            self._stamps.append(stamps_s)
            return []
        # the scan open before this batch ends at the first cut; the scans between later cuts are
        # views of this batch, merged into groups of at most CHUNK_PACKETS packets per decode call
        self._raw.append(raw[:cuts[0]])
        self._stamps.append(stamps_s[:cuts[0]])
        head_raw, head_stamps = self._take_pending()
        groups = [(head_raw, head_stamps, [len(head_raw)])]
        group_start, lengths, prev = cuts[0], [], cuts[0]
        for cut in cuts[1:]:
            if lengths and cut - group_start > CHUNK_PACKETS:
                groups.append((raw[group_start:prev], stamps_s[group_start:prev], lengths))
                group_start, lengths = prev, []
            lengths.append(cut - prev)
            prev = cut
        if lengths:
            groups.append((raw[group_start:prev], stamps_s[group_start:prev], lengths))
        self._raw.append(raw[prev:])
        self._stamps.append(stamps_s[prev:])
        return self._decode(groups)

    def finish(self) -> list[Scan]:
        """The last, usually partial, scan."""
        raw, stamps = self._take_pending()
        return self._decode([(raw, stamps, [len(raw)])])

    def _take_pending(self) -> tuple[np.ndarray, np.ndarray]:
        raw = self._raw[0] if len(self._raw) == 1 else (
            np.concatenate(self._raw) if self._raw else np.zeros((0, PACKET_SIZE), np.uint8))
        stamps = self._stamps[0] if len(self._stamps) == 1 else (
            np.concatenate(self._stamps) if self._stamps else np.zeros(0))
        self._raw, self._stamps = [], []
        return raw, stamps

    def _decode(self, groups: list[tuple[np.ndarray, np.ndarray, list[int]]]) -> list[Scan]:
        """Decode groups of complete scans (a decode call has a fixed cost, so short scans share one);
        each scan's points are a view into its group's arrays, never a copy."""
        groups = [g for g in groups if len(g[0])]
        if not groups:
            return []
        starts = self._seen + np.cumsum([0] + [len(g[0]) for g in groups])
        self._seen = int(starts[-1])
        results = [self._decode_group(g) for g in groups]
        scans = []
        for (raw, stamps, lengths), start, (points, problems) in zip(groups, starts.tolist(), results):
            self.problems.extend(problems, offset=start)
            ends = np.cumsum(lengths)
            cuts = np.searchsorted(points.packet, ends).tolist()
            for end, length, a, b in zip(ends.tolist(), lengths, [0] + cuts[:-1], cuts):
                if length == 0:
                    continue
                stamp = float(stamps[end - 1])
                if self.time_source == "sensor":
                    stamp = float(sensor_time_s(PacketFields(raw[end - 1:end]).timestamp, stamps[end - 1:end])[0])
                scans.append(scan_from_points(self._next_index, stamp, points.select(slice(a, b)), length))
                self._next_index += 1
        return scans

    def _decode_group(self, group: tuple[np.ndarray, np.ndarray, list[int]]) -> tuple[DecodedPoints, PacketProblems]:
        raw, stamps, _ = group
        return decode_packets(raw, self.model, stamps, **self.decode_kw)


def assemble_scans(
    raw: np.ndarray, stamps_s: np.ndarray, model: SensorModel, cut_angle: float | None = None, **kw,
) -> Iterator[Scan]:
    """Every scan of a packet sequence, the last partial one included."""
    assembler = ScanAssembler(model, cut_angle, **kw)
    step = 8192
    for start in range(0, len(raw), step):
        yield from assembler.add(raw[start:start + step], stamps_s[start:start + step])
    yield from assembler.finish()
