"""Reading a litmap recording, finalised or cut short.

The reader does not trust the summary section: it scans records from the start, so a recording cut by a
crash or ``kill -9`` still yields every complete message (including the readable part of a cut chunk).
"""

from __future__ import annotations

import heapq
import io
import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.records import Channel, Metadata, Schema
from mcap_ros2._dynamic import generate_dynamic

from recorder.velodyne.packet import PACKET_SIZE

from .schemas import (
    CAMERA_INFO_TOPIC_SUFFIX,
    EXPOSURE_TOPIC_SUFFIX,
        MAGIC,
    POSITION_TOPIC,
    VELODYNE_TOPIC,
    RecordingError,
    camera_exposure_topic,
    camera_image_topic,
    camera_info_topic,
    camera_of_topic,
    decode_position_packet,
    decode_velodyne_scan,
)


@dataclass
class RawMessage:
    """One MCAP message; ``data`` may be a memoryview into a decompressed chunk."""

    topic: str
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes | memoryview


@dataclass
class CompressedImageMsg:
    camera: str
    stamp_ns: int
    log_time_ns: int
    format: str
    data: bytes


@dataclass
class CameraExposureMsg:
    camera: str
    stamp_ns: int  # the frame's capture stamp
    exposure_s: float
    gain: float


@dataclass
class CameraInfoMsg:
    camera: str
    stamp_ns: int
    width: int
    height: int
    distortion_model: str
    K: np.ndarray
    D: np.ndarray
    R: np.ndarray
    P: np.ndarray


@dataclass
class TopicSummary:
    topic: str
    schema_name: str
    message_count: int
    first_log_time_ns: int
    last_log_time_ns: int


@dataclass
class RecordingSummary:
    topics: dict[str, TopicSummary]
    start_ns: int | None
    end_ns: int | None
    metadata: dict[str, dict[str, str]]
    truncated: bool
    problem: str | None


@dataclass
class _Unit:
    """A chunk (or a loose message record) in file order, decoded only when iterated."""

    offset: int  # offset of the record's opcode byte
    length: int  # record body length as declared
    start_ns: int
    is_chunk: bool
    complete: bool
    channel_ids: set[int] = field(default_factory=set)


def _stream(body: bytes | memoryview) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(bytes(body)))


class _Index:
    """First pass over the file: record headers only, chunk bodies are skipped with seeks."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.units: list[_Unit] = []
        self.index_counts: dict[
            int, list[int]
        ] = {}  # channel id -> [count, first, last] from message indexes
        self.finalised = False
        self.problem: str | None = None
        try:
            self._file = open(path, "rb")  # noqa: SIM115 - closed in close()
        except OSError as err:
            raise RecordingError(f"{path}: cannot open recording: {err.strerror}") from None
        self.size = os.fstat(self._file.fileno()).st_size
        if self._file.read(8) != MAGIC:
            self._file.close()
            raise RecordingError(f"{path}: not an MCAP recording (bad magic bytes)")
        self._scan()

    def _scan(self) -> None:
        f, pos, in_data = self._file, 8, True
        while True:
            f.seek(pos)
            head = f.read(9)
            if len(head) == 0:
                self.problem = f"{self.path}: recording ends at byte {pos} without a footer (not finalised)"
                return
            if len(head) < 9:
                self.problem = f"{self.path}: recording cut inside a record header at byte {pos}"
                return
            opcode, length = struct.unpack("<BQ", head)
            end = pos + 9 + length
            if end > self.size:
                self.problem = (
                    f"{self.path}: recording cut at byte {self.size} inside a record "
                    f"(opcode 0x{opcode:02x}) starting at byte {pos}"
                )
                if opcode == 0x06 and in_data:
                    first = f.read(8)
                    if len(first) == 8:
                        self.units.append(_Unit(pos, length, struct.unpack("<Q", first)[0], True, False))
                return
            if opcode == 0x06:  # chunk
                (start,) = struct.unpack("<Q", f.read(8))
                if in_data:
                    self.units.append(_Unit(pos, length, start, True, True))
            elif opcode == 0x07:  # message index: belongs to the chunk just before it
                cid, rlen = struct.unpack("<HI", f.read(6))
                times = np.frombuffer(f.read(rlen), dtype="<u8")[0::2]
                if self.units and self.units[-1].is_chunk and in_data:
                    self.units[-1].channel_ids.add(cid)
                if times.size:
                    c = self.index_counts.setdefault(cid, [0, int(times.min()), int(times.max())])
                    c[0] += times.size
                    c[1], c[2] = min(c[1], int(times.min())), max(c[2], int(times.max()))
            elif opcode == 0x05:  # loose message outside a chunk
                _cid, _seq, log_time = struct.unpack("<HIQ", f.read(14))
                if in_data:
                    self.units.append(_Unit(pos, length, log_time, False, True, {_cid}))
            elif opcode in (0x03, 0x04, 0x0C):
                body = f.read(length)
                if opcode == 0x03:
                    s = Schema.read(_stream(body))
                    self.schemas[s.id] = s
                elif opcode == 0x04:
                    c = Channel.read(_stream(body))
                    self.channels[c.id] = c
                else:
                    m = Metadata.read(_stream(body))
                    self.metadata.setdefault(m.name, {}).update(m.metadata)
            elif opcode == 0x0F:  # data end: what follows is the summary section
                in_data = False
            elif opcode == 0x02:  # footer, then the closing magic
                f.seek(end)
                if f.read(8) == MAGIC:
                    self.finalised = True
                else:
                    self.problem = f"{self.path}: recording cut after its footer (closing magic missing)"
                return
            elif opcode not in (0x01, 0x08, 0x09, 0x0A, 0x0B, 0x0D, 0x0E):
                self.problem = (
                    f"{self.path}: unknown record opcode 0x{opcode:02x} at byte {pos}; stopped there"
                )
                return
            pos = end

    def read_unit(self, unit: _Unit) -> bytes | memoryview:
        """Uncompressed records of a chunk (possibly partial), or the body of a loose message."""
        self._file.seek(unit.offset + 9)
        body = memoryview(self._file.read(unit.length))
        if not unit.is_chunk:
            return body
        try:
            _s, _e, usize, _crc, clen = struct.unpack_from("<QQQII", body, 0)
            compression = bytes(body[32 : 32 + clen]).decode()
            (dlen,) = struct.unpack_from("<Q", body, 32 + clen)
        except struct.error:
            return b""
        data = body[40 + clen : 40 + clen + dlen]
        if compression == "":
            return data
        if compression == "zstd":
            if unit.complete:
                return zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
            try:  # a cut chunk: keep whatever decompresses
                return zstandard.ZstdDecompressor().decompressobj().decompress(bytes(data))
            except zstandard.ZstdError:
                return b""
        if compression == "lz4":
            import lz4.frame

            if unit.complete:
                return lz4.frame.decompress(bytes(data))
            try:
                dec = lz4.frame.LZ4FrameDecompressor()
                return dec.decompress(bytes(data))
            except RuntimeError:
                return b""
        raise RecordingError(
            f"{self.path}: chunk at byte {unit.offset} uses unsupported compression {compression!r}"
        )

    def close(self) -> None:
        self._file.close()


def _chunk_records(buf: bytes | memoryview) -> Iterator[tuple[int, memoryview]]:
    """(opcode, body) of every complete record in a chunk's uncompressed data."""
    mv, pos, n = memoryview(buf), 0, len(buf)
    while pos + 9 <= n:
        opcode, length = struct.unpack_from("<BQ", mv, pos)
        if pos + 9 + length > n:
            return
        yield opcode, mv[pos + 9 : pos + 9 + length]
        pos += 9 + length


class RecordingReader:
    """Reads a litmap recording, finalised or cut short; ``truncated``/``problem`` say what was missing."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._index = _Index(self.path)
        self.truncated = not self._index.finalised
        self.problem = self._index.problem

    def close(self) -> None:
        self._index.close()

    def __enter__(self) -> RecordingReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Every complete message (of ``topics``), in log-time order across chunks."""
        idx = self._index
        wanted = None if topics is None else set(topics)
        units = idx.units
        suffix_min = [0] * len(units)
        m = 1 << 64
        for i in range(len(units) - 1, -1, -1):
            m = min(m, units[i].start_ns)
            suffix_min[i] = m
        heap: list[tuple[int, int, RawMessage]] = []
        counter = 0
        for i, unit in enumerate(units):
            while heap and heap[0][0] < suffix_min[i]:
                yield heapq.heappop(heap)[2]
            if (
                wanted is not None
                and unit.channel_ids
                and all(c in idx.channels and idx.channels[c].topic not in wanted for c in unit.channel_ids)
            ):
                continue
            try:
                data = idx.read_unit(unit)
            except (zstandard.ZstdError, RuntimeError, ValueError) as err:
                self.problem = self.problem or f"{self.path}: chunk at byte {unit.offset} unreadable: {err}"
                continue
            records = _chunk_records(data) if unit.is_chunk else iter([(0x05, memoryview(data))])
            for opcode, body in records:
                if opcode == 0x05:
                    cid, seq, log_t, pub_t = struct.unpack_from("<HIQQ", body, 0)
                    ch = idx.channels.get(cid)
                    if ch is None or (wanted is not None and ch.topic not in wanted):
                        continue
                    schema = idx.schemas.get(ch.schema_id)
                    msg = RawMessage(ch.topic, schema.name if schema else "", log_t, pub_t, seq, body[22:])
                    heapq.heappush(heap, (log_t, counter, msg))
                    counter += 1
                elif opcode == 0x03:
                    s = Schema.read(_stream(body))
                    idx.schemas.setdefault(s.id, s)
                elif opcode == 0x04:
                    c = Channel.read(_stream(body))
                    idx.channels.setdefault(c.id, c)
        while heap:
            yield heapq.heappop(heap)[2]

    def summary(self) -> RecordingSummary:
        """Per-topic counts and times: from message indexes when finalised, else by reading every message."""
        idx = self._index
        topics: dict[str, TopicSummary] = {}

        def add(topic: str, schema: str, count: int, first: int, last: int) -> None:
            t = topics.get(topic)
            if t is None:
                topics[topic] = TopicSummary(topic, schema, count, first, last)
            else:
                t.message_count += count
                t.first_log_time_ns = min(t.first_log_time_ns, first)
                t.last_log_time_ns = max(t.last_log_time_ns, last)

        if (
            idx.finalised
            and all(c in idx.channels for c in idx.index_counts)
            and all(u.channel_ids for u in idx.units)
        ):
            for cid, (count, first, last) in idx.index_counts.items():
                ch = idx.channels[cid]
                schema = idx.schemas.get(ch.schema_id)
                add(ch.topic, schema.name if schema else "", count, first, last)
        else:
            for msg in self.messages():
                add(msg.topic, msg.schema_name, 1, msg.log_time_ns, msg.log_time_ns)
        start = min((t.first_log_time_ns for t in topics.values()), default=None)
        end = max((t.last_log_time_ns for t in topics.values()), default=None)
        return RecordingSummary(topics, start, end, self.metadata(), self.truncated, self.problem)

    def metadata(self) -> dict[str, dict[str, str]]:
        return {k: dict(v) for k, v in self._index.metadata.items()}

    def velodyne_messages(self) -> Iterator[tuple[np.ndarray, np.ndarray, int]]:
        """(packets (N,1206) uint8, receive stamps (N,) int64 ns, log time ns) per VelodyneScan message.

        A message holds a slice of the packet stream, not necessarily a rotation (the recorder writes about
        0.1 s per message); rotations are cut from the packets (`recorder.velodyne.ScanAssembler`)."""
        for msg in self.messages([VELODYNE_TOPIC]):
            packets, stamps, _stamp, _frame = decode_velodyne_scan(msg.data)
            yield packets, stamps, msg.log_time_ns

    def velodyne_packets(self) -> tuple[np.ndarray, np.ndarray]:
        """All data packets concatenated: (packets (N,1206) uint8, stamps (N,) int64 ns)."""
        scans = list(self.velodyne_messages())
        if not scans:
            return np.zeros((0, PACKET_SIZE), np.uint8), np.zeros(0, np.int64)
        return np.concatenate([s[0] for s in scans]), np.concatenate([s[1] for s in scans])

    def position_packets(self) -> Iterator[tuple[bytes, int]]:
        for msg in self.messages([POSITION_TOPIC]):
            yield decode_position_packet(msg.data)

    def cameras(self) -> list[str]:
        """Camera names that have an image topic (scans the file if it was not finalised)."""
        topics = (
            {c.topic for c in self._index.channels.values()}
            if not self.truncated
            else set(self.summary().topics)
        )
        return sorted(name for t in topics if (name := camera_of_topic(t)) is not None)

    def decoded(self, topics: list[str]) -> Iterator[tuple[RawMessage, Any]]:
        """Messages of `topics` in log-time order with their decoded ROS message."""
        decoders: dict[str, Any] = {}
        for msg in self.messages(topics):
            dec = decoders.get(msg.schema_name)
            if dec is None:
                schema = next(s for s in self._index.schemas.values() if s.name == msg.schema_name)
                dec = generate_dynamic(schema.name, schema.data.decode())[schema.name]
                decoders[msg.schema_name] = dec
            yield msg, dec(bytes(msg.data))

    def images(self, camera: str | None = None) -> Iterator[CompressedImageMsg]:
        cams = [camera] if camera else self.cameras()
        for msg, m in self.decoded([camera_image_topic(c) for c in cams]):
            st = m.header.stamp
            yield CompressedImageMsg(
                camera_of_topic(msg.topic) or "",
                st.sec * 1_000_000_000 + st.nanosec,
                msg.log_time_ns,
                m.format,
                bytes(m.data),
            )

    def exposures(self, camera: str | None = None) -> Iterator[CameraExposureMsg]:
        """Exposure time and gain per frame, for cameras that reported them (none for the others)."""
        cams = [camera] if camera else self.cameras()
        for msg, m in self.decoded([camera_exposure_topic(c) for c in cams]):
            st = m.header.stamp
            yield CameraExposureMsg(camera_of_topic(msg.topic, EXPOSURE_TOPIC_SUFFIX) or "",
                                    st.sec * 1_000_000_000 + st.nanosec, float(m.exposure_s), float(m.gain))

    def camera_infos(self, camera: str | None = None) -> Iterator[CameraInfoMsg]:
        cams = [camera] if camera else self.cameras()
        for msg, m in self.decoded([camera_info_topic(c) for c in cams]):
            st = m.header.stamp
            yield CameraInfoMsg(
                camera_of_topic(msg.topic, CAMERA_INFO_TOPIC_SUFFIX) or "",
                st.sec * 1_000_000_000 + st.nanosec,
                m.width,
                m.height,
                m.distortion_model,
                np.array(m.k).reshape(3, 3),
                np.array(m.d, dtype=float),
                np.array(m.r).reshape(3, 3),
                np.array(m.p).reshape(3, 4),
            )
