"""Reading a litmap recording, finalised, cut short or damaged.

The reader does not trust the summary section: it scans records from the start (`index.RecordIndex`), so
a recording cut by a crash or ``kill -9`` still yields every complete message (including the readable part
of a cut chunk). Every chunk's CRC is checked where the file has one: a chunk that fails it, or that does
not decompress, is reported (topics, time range, byte offset) and skipped, or with `salvage_suspect`
read message by message with a warning that its content is suspect.
"""

from __future__ import annotations

import heapq
import os
import struct
import threading
import zlib
from collections.abc import Iterable, Iterator
from concurrent.futures import CancelledError, Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.records import Channel, Schema
from mcap_ros2._dynamic import generate_dynamic

from recorder.velodyne.packet import PACKET_SIZE

from .index import RECORD_ERRORS, RecordIndex, Unit, chunk_header, parse_record
from .schemas import (
    CAMERA_INFO_TOPIC_SUFFIX,
    EXPOSURE_TOPIC_SUFFIX,
    POSITION_TOPIC,
    VELODYNE_TOPIC,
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
    damaged: bool = False
    problems: list[str] = field(default_factory=list)


@dataclass
class ChunkDamage:
    """A chunk that failed its CRC or did not decompress: where, what it held, what became of it."""

    offset: int
    start_ns: int
    end_ns: int
    topics: list[str]
    reason: str
    salvaged: int = -1  # messages read from it anyway (salvage_suspect), -1 when skipped

    def message(self, path: Path) -> str:
        topics = ", ".join(self.topics) if self.topics else "topics unknown"
        fate = (f"salvaged {self.salvaged} message(s) from it, their content is suspect" if self.salvaged >= 0
                else "skipped (litmap recover --salvage-suspect reads it message by message)")
        return (f"{path}: chunk at byte {self.offset} ({topics}; log time {_when(self.start_ns)} to "
                f"{_when(self.end_ns)}) {self.reason}: {fate}")


def _when(ns: int) -> str:
    try:
        return datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).isoformat(timespec="milliseconds")
    except (OverflowError, OSError, ValueError):
        return f"{ns} ns"


class _ChunkError(Exception):
    """A chunk cannot be used as it is; carries the partial data a salvage may still read."""

    def __init__(self, reason: str, partial: bytes | memoryview = b"") -> None:
        super().__init__(reason)
        self.reason, self.partial = reason, partial


def _chunk_records(buf: bytes | memoryview) -> Iterator[tuple[int, memoryview]]:
    """(opcode, body) of every complete record in a chunk's uncompressed data."""
    mv, pos, n = memoryview(buf), 0, len(buf)
    while pos + 9 <= n:
        opcode, length = struct.unpack_from("<BQ", mv, pos)
        if pos + 9 + length > n:
            return
        yield opcode, mv[pos + 9 : pos + 9 + length]
        pos += 9 + length




def _decompress(unit: Unit, compression: str, data: memoryview, usize: int) -> bytes | memoryview:
    """A chunk's records: whole for a complete chunk, else whatever decompresses (a cut chunk)."""
    if compression == "":
        return data
    if compression == "zstd":
        if unit.complete:
            try:
                return zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
            except zstandard.ZstdError as err:
                raise _ChunkError(f"does not decompress (zstd: {err})", _zstd_prefix(data)) from None
        return _zstd_prefix(data)
    if compression == "lz4":
        import lz4.frame

        try:
            return lz4.frame.decompress(bytes(data)) if unit.complete else \
                lz4.frame.LZ4FrameDecompressor().decompress(bytes(data))
        except RuntimeError as err:
            if unit.complete:
                raise _ChunkError(f"does not decompress (lz4: {err})") from None
            return b""
    raise _ChunkError(f"uses unsupported compression {compression!r}")


def _zstd_prefix(data: memoryview, step: int = 1 << 14) -> bytes:
    """The bytes a damaged or cut zstd frame yields before it breaks, fed in pieces so the blocks before
    the damage survive (records end where they end)."""
    dec = zstandard.ZstdDecompressor().decompressobj()
    out = []
    try:
        for i in range(0, len(data), step):
            out.append(dec.decompress(bytes(data[i:i + step])))
    except zstandard.ZstdError:
        pass
    return b"".join(out)


CHUNK_READER_PREFIX = "chunk-reading"  # the thread that loads the next chunk ahead of the one being read
_loader: ThreadPoolExecutor | None = None
_loader_lock = threading.Lock()


def _chunk_loader() -> ThreadPoolExecutor:
    """The one thread, process-wide, that loads chunks ahead for every reader."""
    global _loader
    with _loader_lock:
        if _loader is None:
            _loader = ThreadPoolExecutor(1, thread_name_prefix=CHUNK_READER_PREFIX)
        return _loader


def _forget_loader() -> None:
    global _loader, _loader_lock
    _loader, _loader_lock = None, threading.Lock()  # a forked child has the pool object, not its thread


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_loader)


class RecordingReader:
    """Reads a litmap recording, finalised, cut short or damaged.

    ``truncated``: not finalised (cut by a crash); ``damaged``: a chunk failed its CRC, did not decompress
    or was skipped as unreadable; ``problems``: one line for each, naming the file (``problem`` is the
    first). ``salvage_suspect`` reads damaged chunks message by message instead of skipping them.
    """

    def __init__(self, path: str | os.PathLike[str], *, salvage_suspect: bool = False,
                 index: RecordIndex | None = None) -> None:
        """`index`: another reader's `index` of this file, so that its scan is not made again."""
        self.path = Path(path)
        if index is not None and index.path.resolve() != self.path.resolve():
            raise ValueError(f"the scan of {index.path} given to read {self.path}")
        self._index = index.reopened() if index is not None else RecordIndex(self.path)
        self.salvage_suspect = salvage_suspect
        self.truncated = not self._index.finalised
        self.problems: list[str] = []
        self.chunk_damage: dict[int, ChunkDamage] = {}
        self.suspect_messages = 0
        self.undecodable = 0  # messages whose payload is not what their schema says (skipped)
        self._loading: dict[Future, int] = {}  # chunks being loaded ahead (`_load_ahead`), by the loader's pid
        idx = self._index
        for line in [idx.truncated_problem, *idx.damage, idx.index_note]:
            if line:
                self._problem(line)

    @property
    def index(self) -> RecordIndex:
        """The file's scan, for another reader of it (`RecordingReader(path, index=...)`)."""
        return self._index

    @property
    def problem(self) -> str | None:
        return self.problems[0] if self.problems else None

    @property
    def damaged(self) -> bool:
        return bool(self._index.damage or self.chunk_damage or self.undecodable)

    def _problem(self, line: str) -> None:
        if line not in self.problems:
            self.problems.append(line)

    def close(self) -> None:
        for future, pid in list(self._loading.items()):  # (nothing reads the file once it is closed)
            if pid == os.getpid() and not future.cancel():  # (a forked child has no thread finishing its parent's)
                future.exception()
        self._loading.clear()
        self._index.close()

    def __enter__(self) -> RecordingReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------------------------ messages
    def _skippable(self, unit: Unit, wanted: set[str] | None) -> bool:
        """A chunk holding none of the wanted topics, by its message indexes, when they can be trusted."""
        idx = self._index
        if wanted is None or not idx.index_trusted or not unit.channel_ids:
            return False
        return all(idx.channels[c].topic not in wanted for c in unit.channel_ids)

    def _unit_records(self, unit: Unit, loading: Future | None = None) -> Iterator[tuple[int, memoryview]]:
        """The records of one unit (`loading`: its chunk's data being loaded ahead); a damaged chunk is
        reported once and skipped or salvaged."""
        idx = self._index
        if not unit.is_chunk:
            idx.file.seek(unit.offset + 9)
            yield 0x05, memoryview(idx.file.read(unit.length))
            return
        try:
            data = self._loaded(unit, loading)
        except _ChunkError as err:
            damage = self.chunk_damage.get(unit.offset)
            if damage is None:
                topics = sorted({idx.channels[c].topic for c in unit.channel_ids if c in idx.channels})
                damage = ChunkDamage(unit.offset, unit.start_ns, unit.end_ns, topics, err.reason)
                self.chunk_damage[unit.offset] = damage
            if not self.salvage_suspect:
                self._learn_definitions(err.partial)
                self._problem(damage.message(self.path))
                return
            count = 0
            for opcode, body in _chunk_records(err.partial):
                count += opcode == 0x05
                yield opcode, body
            if damage.salvaged < 0:
                damage.salvaged = count
                self.suspect_messages += count
            self._problem(damage.message(self.path))
            return
        yield from _chunk_records(data)

    def _loaded(self, unit: Unit, loading: Future | None) -> bytes | memoryview:
        """The chunk's records: as loaded ahead, else (not loaded ahead, or the load cancelled by `close`) here."""
        if loading is not None:
            try:
                return loading.result()
            except CancelledError:
                pass
        return self._chunk_data(unit)

    def _chunk_data(self, unit: Unit) -> bytes | memoryview:
        """The chunk's records, decompressed and checked (on any thread: the file is read by offset)."""
        idx = self._index
        # a cut chunk's length field may be damaged too: never ask for more than the file holds
        body = memoryview(os.pread(idx.file.fileno(), max(0, min(unit.length, idx.size - unit.offset - 9)),
                                   unit.offset + 9))
        header = chunk_header(body, unit.length) if unit.complete else None
        if unit.complete and header is None:
            raise _ChunkError("has a damaged header")
        if header is None:  # a chunk cut by the end of the file: its header is all that is sure
            try:
                _s, _e, usize, crc, clen = struct.unpack_from("<QQQII", body, 0)
                compression = bytes(body[32:32 + clen]).decode()
                start = 40 + clen
            except (struct.error, UnicodeDecodeError):
                return b""
        else:
            _s, _e, usize, crc, compression, start = header
        data = _decompress(unit, compression, body[start:], usize)
        if unit.complete and crc and zlib.crc32(data) != crc:
            raise _ChunkError("failed its CRC check (its bytes were altered)", data)
        return data

    def _learn_definitions(self, partial: bytes | memoryview) -> None:
        """Schemas and channels of a skipped chunk (definitions, not data), so a cut file whose
        damaged chunk introduced a topic still reads that topic's later, intact chunks."""
        for opcode, body in _chunk_records(partial):
            self._definition(opcode, body)

    def _definition(self, opcode: int, body: memoryview) -> None:
        idx = self._index
        try:
            if opcode == 0x03:
                s = parse_record(Schema, body)
                idx.schemas.setdefault(s.id, s)
            elif opcode == 0x04:
                c = parse_record(Channel, body)
                idx.channels.setdefault(c.id, c)
        except RECORD_ERRORS:
            self.undecodable += 1
            self._problem(f"{self.path}: an unreadable schema or channel record was skipped")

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
        ahead: tuple[int, Future, int] | None = None  # the next chunk loading: (unit number, its data, pid)
        for i, unit in enumerate(units):
            while heap and heap[0][0] < suffix_min[i]:
                yield heapq.heappop(heap)[2]
            if self._skippable(unit, wanted):
                continue
            loading = ahead[1] if ahead is not None and ahead[0] == i and ahead[2] == os.getpid() else None
            ahead = self._load_ahead(units, i, wanted)
            for opcode, body in self._unit_records(unit, loading):
                if opcode != 0x05:
                    self._definition(opcode, body)
                    continue
                if len(body) < 22:
                    self.undecodable += 1
                    continue
                cid, seq, log_t, pub_t = struct.unpack_from("<HIQQ", body, 0)
                ch = idx.channels.get(cid)
                if ch is None or (wanted is not None and ch.topic not in wanted):
                    continue
                schema = idx.schemas.get(ch.schema_id)
                msg = RawMessage(ch.topic, schema.name if schema else "", log_t, pub_t, seq, body[22:])
                heapq.heappush(heap, (log_t, counter, msg))
                counter += 1
        while heap:
            yield heapq.heappop(heap)[2]

    def _load_ahead(self, units: list[Unit], i: int, wanted: set[str] | None) -> tuple[int, Future, int] | None:
        """The next chunk after unit `i` that `messages` will read, sent to load (read, decompress, check)
        on the reading thread while unit `i`'s records are taken: it lets go of Python's lock for all
        three, so the reading overlaps the caller's work (a replay's main thread spent an eighth of its time
        there). A chunk whose channels are not known yet is loaded too (it may turn out skippable)."""
        for j in range(i + 1, len(units)):
            unit = units[j]
            if not unit.is_chunk:
                return None  # (a loose record is read in place)
            try:
                if self._skippable(unit, wanted):
                    continue
            except KeyError:
                pass
            future = _chunk_loader().submit(self._chunk_data, unit)
            self._loading[future] = os.getpid()
            future.add_done_callback(lambda done: self._loading.pop(done, None))
            return j, future, os.getpid()
        return None

    # ------------------------------------------------------------------------------------ summaries
    def summary(self, *, from_index: bool = True) -> RecordingSummary:
        """Per-topic counts and times: from the message indexes when they can be trusted (and
        `from_index`), else by reading every message (which also checks every chunk's CRC)."""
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

        if from_index and idx.index_trusted:
            for cid, (count, first, last) in idx.index_summary().items():
                ch = idx.channels[cid]
                schema = idx.schemas.get(ch.schema_id)
                add(ch.topic, schema.name if schema else "", count, first, last)
        else:
            for msg in self.messages():
                add(msg.topic, msg.schema_name, 1, msg.log_time_ns, msg.log_time_ns)
        start = min((t.first_log_time_ns for t in topics.values()), default=None)
        end = max((t.last_log_time_ns for t in topics.values()), default=None)
        return RecordingSummary(topics, start, end, self.metadata(), self.truncated, self.problem, self.damaged,
                                list(self.problems))

    def metadata(self) -> dict[str, dict[str, str]]:
        return {k: dict(v) for k, v in self._index.metadata.items()}

    def schema_text(self, name: str) -> str:
        """The message definition a schema of this name carries in the file ('' when unknown)."""
        for s in self._index.schemas.values():
            if s.name == name:
                return s.data.decode(errors="replace")
        return ""

    # ------------------------------------------------------------------------------------ decoded
    def _bad_message(self, msg: RawMessage, err: Exception) -> None:
        self.undecodable += 1
        self._problem(f"{self.path}: a {msg.topic} message at log time {_when(msg.log_time_ns)} is not a valid "
                      f"{msg.schema_name or 'message'} ({err}); such messages skipped")

    def velodyne_messages(self, topic: str = VELODYNE_TOPIC) -> Iterator[tuple[np.ndarray, np.ndarray, int]]:
        """(packets (N,1206) uint8, receive stamps (N,) int64 ns, log time ns) per VelodyneScan message.

        A message holds a slice of the packet stream, not necessarily a rotation (the recorder writes about
        0.1 s per message); rotations are cut from the packets (`recorder.velodyne.ScanAssembler`)."""
        for msg in self.messages([topic]):
            try:
                packets, stamps, _stamp, _frame = decode_velodyne_scan(msg.data)
            except (ValueError, struct.error) as err:
                self._bad_message(msg, err)
                continue
            yield packets, stamps, msg.log_time_ns

    def velodyne_packets(self) -> tuple[np.ndarray, np.ndarray]:
        """All data packets concatenated: (packets (N,1206) uint8, stamps (N,) int64 ns)."""
        scans = list(self.velodyne_messages())
        if not scans:
            return np.zeros((0, PACKET_SIZE), np.uint8), np.zeros(0, np.int64)
        return np.concatenate([s[0] for s in scans]), np.concatenate([s[1] for s in scans])

    def position_packets(self) -> Iterator[tuple[bytes, int]]:
        for msg in self.messages([POSITION_TOPIC]):
            try:
                yield decode_position_packet(msg.data)
            except (ValueError, struct.error) as err:
                self._bad_message(msg, err)

    def cameras(self) -> list[str]:
        """Camera names that have an image topic (scans the file unless its indexes are trusted)."""
        topics = ({c.topic for c in self._index.channels.values()} if self._index.index_trusted
                  else set(self.summary().topics))
        return sorted(name for t in topics if (name := camera_of_topic(t)) is not None)

    def decoded(self, topics: list[str]) -> Iterator[tuple[RawMessage, Any]]:
        """Messages of `topics` in log-time order with their decoded ROS message."""
        decoders: dict[str, Any] = {}
        for msg in self.messages(topics):
            try:
                dec = decoders.get(msg.schema_name)
                if dec is None:
                    text = self.schema_text(msg.schema_name)
                    dec = generate_dynamic(msg.schema_name, text)[msg.schema_name]
                    decoders[msg.schema_name] = dec
                yield msg, dec(bytes(msg.data))
            except DECODE_ERRORS as err:
                self._bad_message(msg, err)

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


# what mcap_ros2's generated decoders raise on bytes that are not the message they claim to be
DECODE_ERRORS = (McapError, ValueError, struct.error, IndexError, KeyError, TypeError, EOFError, RuntimeError)
