"""Packets → rotations (scans).

A scan is cut at packet granularity, as the ROS driver and velodyne-decoder do: a packet belongs to the
scan during which its last block was fired. With `cut_angle=None` a scan ends when the azimuth has come
back round to where the scan's first packet was; with a cut angle (degrees) it ends when the azimuth
passes that angle. A gap longer than `max_duration` (lost packets, a pause) also ends a scan.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator

import numpy as np

from calib.lidar_models import BLOCKS_PER_PACKET, CHANNELS_PER_BLOCK, SensorModel
from calib.types import Scan

from .decode import (
    CHUNK_PACKETS,
    DEFAULT_MAX_RANGE,
    DEFAULT_MIN_RANGE,
    DecodedPoints,
    KernelDecoder,
    decode_packets,
    load_kernels,
    resolve_backend,
    sensor_time_s,
)
from .packet import AZIMUTH_UNITS, PACKET_SIZE, PacketFields, PacketProblems, check_packets, last_block_azimuth

MAX_SCAN_DURATION = 0.3  # s: a rotation at the slowest rate (5 Hz) takes 0.2 s

Span = tuple[np.ndarray, np.ndarray]  # packets (N, 1206) and their receive stamps


def scan_from_points(index: int, stamp: float, points: DecodedPoints, packet_count: int) -> Scan:
    """The Scan of one rotation's decoded points."""
    return Scan(index=index, stamp=stamp, xyz=points.xyz, intensity=points.intensity, ring=points.ring,
                laser=points.laser, azimuth=points.azimuth, time=points.time, return_type=points.return_type,
                packet_count=packet_count)


class ScanCutter:
    """The cut decision, packet by packet (a few integer operations each; the points are never looped).

    `push` is the reference; `cut_batch` runs the same state machine over a batch of raw packets in a
    numba kernel (backend "numba") or through `push` (backend "numpy").
    """

    def __init__(self, cut_angle: float | None = None, max_duration: float = MAX_SCAN_DURATION,
                 backend: str | None = None):
        self.cut = -1 if cut_angle is None or cut_angle < 0 else int(np.floor(cut_angle * 100 + 0.5)) % AZIMUTH_UNITS
        self.max_duration = max_duration
        self.backend = resolve_backend(backend)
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

    def cut_batch(self, raw: np.ndarray, stamps: np.ndarray) -> list[int]:
        """`cuts` for (N, 1206) packets: an invalid packet (`check_packets`) is skipped."""
        if self.backend == "numba":
            return self._cut_kernel(raw, stamps)
        fields = PacketFields(raw)
        ok, _ = check_packets(fields)
        azimuth = np.where(ok, last_block_azimuth(fields), -1)
        return self.cuts(azimuth.tolist(), stamps.tolist())

    def _cut_kernel(self, raw: np.ndarray, stamps: np.ndarray) -> list[int]:
        """kernels.cut_packets, with this object's state passed in and read back."""
        state = np.array([self._initial, self._coverage, self._last_azimuth, self.pending,
                          self._first_stamp is not None], dtype=np.int64)
        first = np.array([0.0 if self._first_stamp is None else self._first_stamp])
        cuts = load_kernels().cut_packets(raw, stamps, self.cut, float(self.max_duration), state, first)
        self._initial, self._coverage, self._last_azimuth, self.pending, has_first = state.tolist()
        self._first_stamp = float(first[0]) if has_first else None
        return cuts.tolist()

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

    Cuts are decided on the raw packets first; a scan still open at the end of a batch waits as raw
    packets, so decoded points are never copied or concatenated. With the numba backend each complete
    scan is decoded by one kernel call into recycled memory (`ScanBuffers`), when it is consumed; the
    numpy backend decodes short scans together in calls of a cache-sized working set (a numpy decode
    call has a large fixed cost), each scan a view of its group's arrays.
    """

    def __init__(
        self, model: SensorModel, cut_angle: float | None = None, *, time_source: str = "host",
        min_range: float = DEFAULT_MIN_RANGE, max_range: float = DEFAULT_MAX_RANGE,
        max_duration: float = MAX_SCAN_DURATION, backend: str | None = None,
    ):
        self.model = model
        self.time_source = time_source
        self.backend = resolve_backend(backend)
        self.decode_kw = dict(time_source=time_source, min_range=min_range, max_range=max_range, backend="numpy")
        self.cutter = ScanCutter(cut_angle, max_duration, backend=self.backend)
        self.problems = PacketProblems()
        if self.backend == "numba":
            self._kernel = KernelDecoder(model, time_source, min_range, max_range)
            self._buffers = ScanBuffers()
        self._raw: list[np.ndarray] = []
        self._stamps: list[np.ndarray] = []
        self._seen = 0  # packets handed to the decoder so far, for problem positions
        self._next_index = 0

    def add(self, raw: np.ndarray, stamps_s: np.ndarray) -> list[Scan]:
        """Feed (N, 1206) packets with receive stamps; returns the scans they completed."""
        return list(self.scans(raw, stamps_s))

    def scans(self, raw: np.ndarray, stamps_s: np.ndarray) -> Iterator[Scan]:
        """`add`, decoding each scan only when the iterator reaches it: a consumer that lets a scan go
        before taking the next gets its memory back (consume it before feeding the next batch)."""
        raw = np.ascontiguousarray(raw, dtype=np.uint8)
        stamps_s = np.ascontiguousarray(stamps_s, dtype=np.float64)
        if len(raw) == 0:
            return iter(())
        cuts = self.cutter.cut_batch(raw, stamps_s)
        if not cuts:
            self._keep(raw, stamps_s)
            return iter(())
        # the scan open before this batch ends at the first cut; the scans between later cuts are views
        self._keep(raw[:cuts[0]], stamps_s[:cuts[0]])
        head = self._take_pending()
        body = raw[cuts[0]:cuts[-1]], stamps_s[cuts[0]:cuts[-1]]
        self._keep(raw[cuts[-1]:], stamps_s[cuts[-1]:])
        return self._decode(head, body, np.diff(cuts).tolist())

    def finish(self) -> list[Scan]:
        """The last, usually partial, scan."""
        head = self._take_pending()
        return list(self._decode(head, (head[0][:0], head[1][:0]), []))

    def _keep(self, raw: np.ndarray, stamps: np.ndarray) -> None:
        self._raw.append(raw)
        self._stamps.append(stamps)

    def _take_pending(self) -> tuple[np.ndarray, np.ndarray]:
        raw = self._raw[0] if len(self._raw) == 1 else (
            np.concatenate(self._raw) if self._raw else np.zeros((0, PACKET_SIZE), np.uint8))
        stamps = self._stamps[0] if len(self._stamps) == 1 else (
            np.concatenate(self._stamps) if self._stamps else np.zeros(0))
        self._raw, self._stamps = [], []
        return raw, stamps

    def _decode(self, head: Span, body: Span, lengths: list[int]) -> Iterator[Scan]:
        """The head scan (open before the batch), then the body's scans of `lengths` packets each; scan
        indices and problem positions are fixed now, the points decoded as the iterator is consumed."""
        spans = [len(head[0])] + lengths if len(head[0]) else lengths
        first_index, first_packet = self._next_index, self._seen
        self._next_index += len(spans)
        self._seen += sum(spans)
        if self.backend == "numba":
            return self._kernel_scans(head, body, lengths, first_index, first_packet)
        return self._numpy_scans(head, body, lengths, first_index, first_packet)

    def _kernel_scans(self, head: Span, body: Span, lengths: list[int], index: int, start: int) -> Iterator[Scan]:
        """One kernel call per scan, each into a recycled buffer."""
        if len(head[0]):
            yield self._kernel_scan(index, start, *head)
            index, start = index + 1, start + len(head[0])
        offset = 0
        for length in lengths:
            yield self._kernel_scan(index, start + offset, body[0][offset:offset + length],
                                    body[1][offset:offset + length])
            index, offset = index + 1, offset + length

    def _kernel_scan(self, index: int, start: int, raw: np.ndarray, stamps: np.ndarray) -> Scan:
        xyz, *columns = out = self._buffers.take(len(raw))
        m, problems, stamp = self._kernel.into(raw, stamps, out)
        if problems.count:
            self.problems.extend(problems, offset=start)
        intensity, ring, laser, azimuth, time, return_type = (c[:m] for c in columns)
        return Scan(index=index, stamp=stamp, xyz=xyz[:, :m].T, intensity=intensity, ring=ring, laser=laser,
                    azimuth=azimuth, time=time, return_type=return_type, packet_count=len(raw))

    def _numpy_scans(self, head: Span, body: Span, lengths: list[int], index: int, start: int) -> Iterator[Scan]:
        """The numpy reference: the head scan alone, then the body's scans in groups of at most
        CHUNK_PACKETS packets per decode call (views of the body), each scan a view of its group's points."""
        groups = [(head[0], head[1], [len(head[0])])] if len(head[0]) else []
        group_start, group, offset = 0, [], 0
        for length in lengths:
            if group and offset + length - group_start > CHUNK_PACKETS:
                groups.append((body[0][group_start:offset], body[1][group_start:offset], group))
                group_start, group = offset, []
            group.append(length)
            offset += length
        if group:
            groups.append((body[0][group_start:offset], body[1][group_start:offset], group))
        for raw, stamps, group_lengths in groups:
            points, problems = decode_packets(raw, self.model, stamps, **self.decode_kw)
            self.problems.extend(problems, offset=start)
            start += len(raw)
            ends = np.cumsum(group_lengths)
            cuts = np.searchsorted(points.packet, ends).tolist()
            for end, length, a, b in zip(ends.tolist(), group_lengths, [0] + cuts[:-1], cuts):
                stamp = float(stamps[end - 1])
                if self.time_source == "sensor":
                    stamp = float(sensor_time_s(PacketFields(raw[end - 1:end]).timestamp, stamps[end - 1:end])[0])
                yield scan_from_points(index, stamp, points.select(slice(a, b)), length)
                index += 1


_POINT_LAYOUT = ((np.float32, 3), (np.uint8, 1), (np.uint16, 1), (np.uint8, 1), (np.uint16, 1), (np.float64, 1),
                 (np.uint8, 1))  # xyz, intensity, ring, laser, azimuth, time, return_type
_POINT_BYTES = sum(np.dtype(t).itemsize * k for t, k in _POINT_LAYOUT)
_SLOTS_PER_PACKET = BLOCKS_PER_PACKET * CHANNELS_PER_BLOCK


def _pool_entry(capacity: int) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """A buffer for `capacity` points and its arrays (see ScanBuffers.take), widest items first so
    every array is aligned."""
    buffer = np.empty(capacity * _POINT_BYTES, np.uint8)
    order = sorted(range(len(_POINT_LAYOUT)), key=lambda i: -np.dtype(_POINT_LAYOUT[i][0]).itemsize)
    views: list[np.ndarray] = [buffer] * len(_POINT_LAYOUT)
    offset = 0
    for i in order:
        dtype, width = _POINT_LAYOUT[i]
        size = np.dtype(dtype).itemsize * width * capacity
        view = buffer[offset:offset + size].view(dtype)
        views[i] = view.reshape(3, capacity) if width == 3 else view
        offset += size
    return buffer, tuple(views)


_probe = [_pool_entry(1)]
_FREE_REFS = sys.getrefcount(_probe[0][0])  # the count of a pooled buffer that nothing else references


class ScanBuffers:
    """Output memory for scans, recycled once no array that lives in it is referenced any more.

    The first write to fresh memory costs a page fault per 4 KiB, measured here as much time as the
    decoding itself. Every view of a buffer, however it was derived, holds a reference to the buffer
    (numpy points a view's base at the array owning the memory), so a buffer that only this pool
    references is free to be written again.
    """

    def __init__(self, keep: int = 4):
        self.keep = keep
        self._pool: list[tuple[np.ndarray, tuple[np.ndarray, ...]]] = []

    def take(self, packets: int) -> tuple[np.ndarray, ...]:
        """(xyz (3, C), intensity, ring, laser, azimuth, time, return_type) for C ≥ 384 × packets points:
        the buffer's own arrays, to be written and then sliced; only those slices keep the buffer."""
        capacity = packets * _SLOTS_PER_PACKET
        for entry in self._pool:
            if len(entry[0]) >= capacity * _POINT_BYTES and sys.getrefcount(entry[0]) == _FREE_REFS:
                return entry[1]
        entry = _pool_entry(capacity * 5 // 4)  # room for slightly longer scans
        if len(self._pool) >= self.keep:
            self._pool.pop(0)
        self._pool.append(entry)
        return entry[1]


def assemble_scans(
    raw: np.ndarray, stamps_s: np.ndarray, model: SensorModel, cut_angle: float | None = None, **kw,
) -> Iterator[Scan]:
    """Every scan of a packet sequence, the last partial one included."""
    assembler = ScanAssembler(model, cut_angle, **kw)
    step = 8192
    for start in range(0, len(raw), step):
        yield from assembler.scans(raw[start:start + step], stamps_s[start:start + step])
    yield from assembler.finish()
