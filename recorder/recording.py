"""MCAP recording layout: the one place that writes and reads litmap recordings.

Recordings use ROS 2 message definitions (CDR, ``ros2msg`` schemas) so Foxglove, Rerun and ``ros2 bag``
open them without litmap. ``/velodyne_packets`` is encoded and decoded here with numpy because it carries
750-3000 packets/s; the low-rate types go through mcap_ros2's serializer.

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
from typing import Any, BinaryIO

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.records import Channel, Metadata, Schema
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from recorder.velodyne.packet import PACKET_SIZE

RECORDER_VERSION = "0.1.0"
MAGIC = b"\x89MCAP0\r\n"

VELODYNE_TOPIC = "/velodyne_packets"
POSITION_TOPIC = "/velodyne_position"
DIAGNOSTICS_TOPIC = "/diagnostics"
METADATA_NAME = "litmap"

_SEP = "=" * 80 + "\n"
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"


def _msgdef(main: str, *deps: str) -> str:
    return main + "".join("\n" + _SEP + d for d in deps)


VELODYNE_SCAN = "velodyne_msgs/msg/VelodyneScan"
VELODYNE_SCAN_DEF = _msgdef(
    "std_msgs/Header header\nVelodynePacket[] packets\n",
    _HEADER,
    _TIME,
    "MSG: velodyne_msgs/VelodynePacket\nbuiltin_interfaces/Time stamp\nuint8[1206] data\n",
)
POSITION_PACKET = "litmap_msgs/msg/VelodynePositionPacket"
POSITION_PACKET_DEF = _msgdef("builtin_interfaces/Time stamp\nuint8[] data\n", _TIME)
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
COMPRESSED_IMAGE_DEF = _msgdef("std_msgs/Header header\nstring format\nuint8[] data\n", _HEADER, _TIME)
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
CAMERA_INFO_DEF = _msgdef(
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\n"
    "float64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\n"
    "RegionOfInterest roi\n",
    _HEADER,
    _TIME,
    "MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\n"
    "bool do_rectify\n",
)
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
DIAGNOSTIC_ARRAY_DEF = _msgdef(
    "std_msgs/Header header\nDiagnosticStatus[] status\n",
    _HEADER,
    _TIME,
    "MSG: diagnostic_msgs/DiagnosticStatus\nbyte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\n"
    "byte level\nstring name\nstring message\nstring hardware_id\nKeyValue[] values\n",
    "MSG: diagnostic_msgs/KeyValue\nstring key\nstring value\n",
)
MSGDEFS: dict[str, str] = {
    VELODYNE_SCAN: VELODYNE_SCAN_DEF,
    POSITION_PACKET: POSITION_PACKET_DEF,
    COMPRESSED_IMAGE: COMPRESSED_IMAGE_DEF,
    CAMERA_INFO: CAMERA_INFO_DEF,
    DIAGNOSTIC_ARRAY: DIAGNOSTIC_ARRAY_DEF,
}

_CDR_LE = b"\x00\x01\x00\x00"
_PACKET_STRIDE = 1216  # int32 sec + uint32 nanosec + 1206 bytes + 2 bytes alignment padding
_PACKET_DTYPE = np.dtype(
    {
        "names": ["sec", "nsec", "data"],
        "formats": ["<i4", "<u4", ("u1", PACKET_SIZE)],
        "offsets": [0, 4, 8],
        "itemsize": 8 + PACKET_SIZE,
    }
)


class RecordingError(Exception):
    """A recording cannot be written or read; the message is one line naming the file."""


def camera_image_topic(camera: str) -> str:
    return f"/{camera}/image_raw/compressed"


def camera_info_topic(camera: str) -> str:
    return f"/{camera}/camera_info"


def _split_ns(ns: int) -> tuple[int, int]:
    return ns // 1_000_000_000, ns % 1_000_000_000


# --------------------------------------------------------------------------------------------- CDR codec


def _header(stamp_ns: int, frame_id: str) -> dict[str, Any]:
    sec, nsec = _split_ns(stamp_ns)
    return {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame_id}


def encode_velodyne_scan(
    packets: np.ndarray, stamps_ns: np.ndarray, header_stamp_ns: int, frame_id: str = "velodyne"
) -> bytes:
    """CDR bytes of a VelodyneScan, built with numpy (no per-packet Python work)."""
    packets = np.asarray(packets, dtype=np.uint8)
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    if packets.ndim != 2 or packets.shape[1] != PACKET_SIZE or stamps_ns.shape != (packets.shape[0],):
        raise ValueError(
            f"packets must be (N, {PACKET_SIZE}) uint8 with N stamps, got {packets.shape} "
            f"and {stamps_ns.shape}"
        )
    n = packets.shape[0]
    fid = frame_id.encode() + b"\x00"
    head = bytearray(struct.pack("<iII", *_split_ns(header_stamp_ns), len(fid)) + fid)
    head += b"\x00" * (-len(head) % 4)
    head += struct.pack("<I", n)
    start = 4 + len(head)
    out = np.zeros(start + max(n * _PACKET_STRIDE - 2, 0), dtype=np.uint8)
    out[:4] = np.frombuffer(_CDR_LE, np.uint8)
    out[4:start] = np.frombuffer(bytes(head), np.uint8)
    if n:
        view = np.ndarray((n,), dtype=_PACKET_DTYPE, buffer=out.data, offset=start, strides=(_PACKET_STRIDE,))
        sec, nsec = np.divmod(stamps_ns, 1_000_000_000)
        view["sec"] = sec
        view["nsec"] = nsec
        view["data"] = packets
    return out.tobytes()


def decode_velodyne_scan(data: bytes | memoryview) -> tuple[np.ndarray, np.ndarray, int, str]:
    """(packets (N,1206) uint8, stamps_ns (N,) int64, header stamp ns, frame_id) from VelodyneScan CDR."""
    buf = memoryview(data)
    if len(buf) < 20 or bytes(buf[:2]) != b"\x00\x01":
        raise ValueError("not a little-endian CDR VelodyneScan message")
    sec, nsec, flen = struct.unpack_from("<iII", buf, 4)
    p = 16 + flen
    frame_id = bytes(buf[16:p]).rstrip(b"\x00").decode(errors="replace")
    p += -(p - 4) % 4
    (n,) = struct.unpack_from("<I", buf, p)
    start = p + 4
    if start + max(n * _PACKET_STRIDE - 2, 0) > len(buf):
        raise ValueError(f"VelodyneScan claims {n} packets but holds only {len(buf) - start} bytes")
    if n == 0:
        return (
            np.zeros((0, PACKET_SIZE), np.uint8),
            np.zeros(0, np.int64),
            sec * 1_000_000_000 + nsec,
            frame_id,
        )
    view = np.ndarray((n,), dtype=_PACKET_DTYPE, buffer=buf, offset=start, strides=(_PACKET_STRIDE,))
    stamps = view["sec"].astype(np.int64) * 1_000_000_000 + view["nsec"]
    return np.ascontiguousarray(view["data"]), stamps, sec * 1_000_000_000 + nsec, frame_id


def encode_position_packet(data: bytes, stamp_ns: int) -> bytes:
    return _CDR_LE + struct.pack("<iII", *_split_ns(stamp_ns), len(data)) + bytes(data)


def decode_position_packet(data: bytes | memoryview) -> tuple[bytes, int]:
    sec, nsec, n = struct.unpack_from("<iII", data, 4)
    return bytes(data[16 : 16 + n]), sec * 1_000_000_000 + nsec


# ------------------------------------------------------------------------------------------------ writer


@dataclass
class DiagnosticStatus:
    """One diagnostic_msgs/DiagnosticStatus: level 0 OK, 1 WARN, 2 ERROR, 3 STALE."""

    name: str
    level: int = 0
    message: str = ""
    hardware_id: str = ""
    values: dict[str, str] = field(default_factory=dict)


class RecordingWriter:
    """Writes a litmap MCAP recording; flushes to the OS after every message so a kill loses one chunk."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        chunk_size: int = 1 << 20,
        compression: str = "zstd",
        metadata: dict[str, str] | None = None,
    ) -> None:
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in comp:
            raise RecordingError(f"{path}: unknown compression {compression!r} (use zstd, lz4 or none)")
        self.path = Path(path)
        try:
            self._file: BinaryIO = open(self.path, "wb")  # noqa: SIM115 - closed in finish()
        except OSError as err:
            raise RecordingError(f"{path}: cannot create recording: {err.strerror}") from None
        self._mcap = McapWriter(
            self._file, chunk_size=chunk_size, compression=comp[compression], index_types=IndexType.ALL
        )
        self._mcap.start(profile="ros2", library=f"litmap-recorder/{RECORDER_VERSION}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._encoders: dict[str, Any] = {}
        self._seq: dict[int, int] = {}
        self._finished = False
        if metadata:
            self.add_metadata(METADATA_NAME, metadata)

    def _channel(self, topic: str, schema_name: str, msgdef: str | None = None) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(schema_name)
            if sid is None:
                text = MSGDEFS[schema_name] if msgdef is None else msgdef
                sid = self._mcap.register_schema(schema_name, "ros2msg", text.encode())
                self._schemas[schema_name] = sid
            cid = self._mcap.register_channel(topic, "cdr", sid)
            self._channels[topic] = cid
        return cid

    def _encode(self, schema_name: str, msg: dict[str, Any]) -> bytes:
        enc = self._encoders.get(schema_name)
        if enc is None:
            enc = serialize_dynamic(schema_name, MSGDEFS[schema_name])[schema_name]
            self._encoders[schema_name] = enc
        return enc(msg)

    def write_raw(
        self,
        topic: str,
        schema_name: str,
        data: bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        *,
        msgdef: str | None = None,
    ) -> None:
        """Write already-encoded CDR bytes (importers, recovery); ``msgdef`` for types not in MSGDEFS."""
        cid = self._channel(topic, schema_name, msgdef)
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        self._mcap.add_message(
            cid,
            log_time=int(log_time_ns),
            data=data,
            publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
            sequence=seq,
        )
        self._file.flush()

    def write_velodyne_scan(
        self,
        packets: np.ndarray,
        stamps_ns: np.ndarray,
        *,
        log_time_ns: int | None = None,
        frame_id: str = "velodyne",
    ) -> None:
        """One VelodyneScan; header stamp and default log time = last packet's receive stamp."""
        stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
        if stamps_ns.size == 0:
            raise RecordingError(f"{self.path}: refusing to write an empty VelodyneScan")
        last = int(stamps_ns[-1])
        data = encode_velodyne_scan(packets, stamps_ns, last, frame_id)
        self.write_raw(
            VELODYNE_TOPIC, VELODYNE_SCAN, data, last if log_time_ns is None else log_time_ns, last
        )

    def write_position_packet(self, data: bytes, stamp_ns: int) -> None:
        self.write_raw(POSITION_TOPIC, POSITION_PACKET, encode_position_packet(data, stamp_ns), stamp_ns)

    def write_compressed_image(
        self,
        camera: str,
        data: bytes,
        stamp_ns: int,
        *,
        log_time_ns: int | None = None,
        format: str = "jpeg",
        frame_id: str | None = None,
    ) -> None:
        msg = {
            "header": _header(stamp_ns, frame_id or camera),
            "format": format,
            "data": bytes(data),
        }
        self.write_raw(
            camera_image_topic(camera),
            COMPRESSED_IMAGE,
            self._encode(COMPRESSED_IMAGE, msg),
            stamp_ns if log_time_ns is None else log_time_ns,
            stamp_ns,
        )

    def write_camera_info(
        self,
        camera: str,
        width: int,
        height: int,
        K: Any,
        D: Iterable[float],
        distortion_model: str,
        stamp_ns: int,
        *,
        frame_id: str | None = None,
        R: Any = None,
        P: Any = None,
        log_time_ns: int | None = None,
    ) -> None:
        """CameraInfo; R defaults to identity and P to [K | 0] (unrectified camera)."""
        k = np.asarray(K, dtype=float).reshape(3, 3)
        r = np.eye(3) if R is None else np.asarray(R, dtype=float).reshape(3, 3)
        p = np.hstack([k, np.zeros((3, 1))]) if P is None else np.asarray(P, dtype=float).reshape(3, 4)
        msg = {
            "header": _header(stamp_ns, frame_id or camera),
            "height": int(height),
            "width": int(width),
            "distortion_model": distortion_model,
            "d": [float(x) for x in D],
            "k": k.ravel().tolist(),
            "r": r.ravel().tolist(),
            "p": p.ravel().tolist(),
            "binning_x": 0,
            "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
        }
        self.write_raw(
            camera_info_topic(camera),
            CAMERA_INFO,
            self._encode(CAMERA_INFO, msg),
            stamp_ns if log_time_ns is None else log_time_ns,
            stamp_ns,
        )

    def write_diagnostics(self, stamp_ns: int, statuses: list[DiagnosticStatus]) -> None:
        msg = {
            "header": _header(stamp_ns, ""),
            "status": [
                {
                    "level": s.level,
                    "name": s.name,
                    "message": s.message,
                    "hardware_id": s.hardware_id,
                    "values": [{"key": k, "value": v} for k, v in s.values.items()],
                }
                for s in statuses
            ],
        }
        self.write_raw(DIAGNOSTICS_TOPIC, DIAGNOSTIC_ARRAY, self._encode(DIAGNOSTIC_ARRAY, msg), stamp_ns)

    def flush_chunk(self, fsync: bool = False) -> None:
        """Close the open chunk now (and fsync), so a crash loses no more than what came after."""
        self._mcap.flush()
        if fsync:
            os.fsync(self._file.fileno())

    @property
    def size(self) -> int:
        """Bytes written so far, for splitting files by size."""
        return self._file.tell()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._mcap.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        self._file.flush()

    def finish(self) -> None:
        """Write the summary section and close; safe to call twice."""
        if not self._finished:
            self._finished = True
            self._mcap.finish()
            self._file.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish()


# ------------------------------------------------------------------------------------------------ reader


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

    def velodyne_scans(self) -> Iterator[tuple[np.ndarray, np.ndarray, int]]:
        """(packets (N,1206) uint8, receive stamps (N,) int64 ns, log time ns) per VelodyneScan message."""
        for msg in self.messages([VELODYNE_TOPIC]):
            packets, stamps, _stamp, _frame = decode_velodyne_scan(msg.data)
            yield packets, stamps, msg.log_time_ns

    def velodyne_packets(self) -> tuple[np.ndarray, np.ndarray]:
        """All data packets concatenated: (packets (N,1206) uint8, stamps (N,) int64 ns)."""
        scans = list(self.velodyne_scans())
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
        return sorted(
            t[1 : -len("/image_raw/compressed")]
            for t in topics
            if t.startswith("/") and t.endswith("/image_raw/compressed")
        )

    def _decoded(self, topics: list[str]) -> Iterator[tuple[RawMessage, Any]]:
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
        for msg, m in self._decoded([camera_image_topic(c) for c in cams]):
            st = m.header.stamp
            yield CompressedImageMsg(
                msg.topic[1 : -len("/image_raw/compressed")],
                st.sec * 1_000_000_000 + st.nanosec,
                msg.log_time_ns,
                m.format,
                bytes(m.data),
            )

    def camera_infos(self, camera: str | None = None) -> Iterator[CameraInfoMsg]:
        cams = [camera] if camera else self.cameras()
        for msg, m in self._decoded([camera_info_topic(c) for c in cams]):
            st = m.header.stamp
            yield CameraInfoMsg(
                msg.topic[1 : -len("/camera_info")],
                st.sec * 1_000_000_000 + st.nanosec,
                m.width,
                m.height,
                m.distortion_model,
                np.array(m.k).reshape(3, 3),
                np.array(m.d, dtype=float),
                np.array(m.r).reshape(3, 3),
                np.array(m.p).reshape(3, 4),
            )


# ---------------------------------------------------------------------------------------------- salvage


@dataclass
class SalvageResult:
    messages: int
    topics: dict[str, int]
    truncated: bool
    problem: str | None


def salvage_messages(path: str | os.PathLike[str]) -> tuple[RecordingReader, Iterator[RawMessage]]:
    """Open a possibly cut recording and iterate every complete message in it (for ``litmap recover``)."""
    reader = RecordingReader(path)
    return reader, reader.messages()


def recover_recording(
    src: str | os.PathLike[str], dst: str | os.PathLike[str], *, chunk_size: int = 1 << 20
) -> SalvageResult:
    """Rewrite every complete message and metadata record of ``src`` into a finalised recording ``dst``."""
    if Path(src).resolve() == Path(dst).resolve():
        raise RecordingError(f"{dst}: recovery output must differ from the input file")
    reader, msgs = salvage_messages(src)
    counts: dict[str, int] = {}
    with reader, RecordingWriter(dst, chunk_size=chunk_size) as out:
        for name, data in reader.metadata().items():
            out.add_metadata(name, data)
        schemas = {s.name: s.data.decode() for s in reader._index.schemas.values()}
        for msg in msgs:
            out.write_raw(
                msg.topic,
                msg.schema_name,
                bytes(msg.data),
                msg.log_time_ns,
                msg.publish_time_ns,
                msgdef=MSGDEFS.get(msg.schema_name) or schemas.get(msg.schema_name, ""),
            )
            counts[msg.topic] = counts.get(msg.topic, 0) + 1
    return SalvageResult(sum(counts.values()), counts, reader.truncated, reader.problem)
