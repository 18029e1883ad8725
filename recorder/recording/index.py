"""The record structure of an MCAP recording, read without trusting it: the first pass of every reader.

Record headers are read from the start (chunk bodies are skipped with seeks), so a file cut by a crash
still lists every complete chunk. Damage is skipped, not followed: a record that cannot be what its
header says (an unknown opcode, a length past the end while intact records follow, a chunk header whose
fields disagree) is reported with its byte range and reading resumes at the next plausible chunk.

The message indexes and the summary section are used to skip chunks only when they agree with each
other (chunk indexes, statistics, the summary CRC); otherwise every reader scans every chunk, so a
damaged index can hide nothing from `info` or `export` that `recover` finds.
"""

from __future__ import annotations

import copy
import io
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel, ChunkIndex, Metadata, Schema, Statistics

from .schemas import MAGIC, RecordingError

RECORD_ERRORS = (McapError, struct.error, ValueError, OverflowError)  # what parsing a damaged record raises
KNOWN_OPCODES = set(range(0x01, 0x10))
COMPRESSIONS = ("", "zstd", "lz4")
MAX_CHUNK = 1 << 31  # larger chunk sizes are damage, not data (the recorder writes ~1 MB chunks)
RESYNC_WINDOW = 1 << 20
RESYNC_OPCODES = (0x06, 0x07, 0x0C, 0x0F)  # records a resynchronisation may land on (all self-checking)


def _finds(window: bytes, opcode: int) -> Iterator[int]:
    """Offsets of `opcode` in the first RESYNC_WINDOW bytes of `window`."""
    needle = bytes([opcode])
    i = window.find(needle)
    while 0 <= i < RESYNC_WINDOW:
        yield i
        i = window.find(needle, i + 1)


@dataclass
class Unit:
    """A chunk (or a loose message record) in file order, decoded only when iterated."""

    offset: int  # offset of the record's opcode byte
    length: int  # record body length as declared
    start_ns: int
    is_chunk: bool
    complete: bool
    end_ns: int = 0
    channel_ids: set[int] = field(default_factory=set)  # from its message indexes (used only if trusted)
    index_counts: dict[int, list[int]] = field(default_factory=dict)  # channel -> [count, first, last] ns
    index_ok: bool = True

    @property
    def index_count(self) -> int:
        return sum(c[0] for c in self.index_counts.values())


def parse_record(cls: type, body: bytes | memoryview):
    """A Schema / Channel / Metadata / ... record whose parse consumes exactly its body, else ValueError."""
    stream = ReadDataStream(io.BytesIO(bytes(body)))
    record = cls.read(stream)
    if stream.count != len(body):
        raise ValueError(f"{cls.__name__} record of {len(body)} bytes parses as {stream.count}")
    return record


def chunk_header(body: bytes | memoryview, length: int) -> tuple[int, int, int, int, str, int] | None:
    """(start ns, end ns, uncompressed size, crc, compression, header length) of a consistent chunk
    header, else None. `body` holds at least the header's first bytes."""
    try:
        start, end, usize, crc, clen = struct.unpack_from("<QQQII", body, 0)
        if clen > 8 or 40 + clen > len(body):
            return None
        compression = bytes(body[32:32 + clen]).decode("ascii")
        (rlen,) = struct.unpack_from("<Q", body, 32 + clen)
    except (struct.error, UnicodeDecodeError):
        return None
    if compression not in COMPRESSIONS or start > end or usize > MAX_CHUNK or 40 + clen + rlen != length:
        return None
    return start, end, usize, crc, compression, 40 + clen


class RecordIndex:
    """First pass over the file: record headers, metadata, damage, and whether the indexes can be trusted."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.units: list[Unit] = []
        self.finalised = False
        self.truncated_problem: str | None = None
        self.damage: list[str] = []  # one line per skipped byte range or unreadable record
        self.index_trusted = False
        self.index_note: str | None = None
        self._summary_channels: dict[int, Channel] = {}
        self._summary_schemas: dict[int, Schema] = {}
        self._chunk_indexes: dict[int, ChunkIndex] = {}
        self._statistics: Statistics | None = None
        self._footer: tuple[int, int, int] | None = None  # (footer offset, summary start, summary crc)
        self.file, self._identity = _opened(path)
        self.size = self._identity[0]
        if self.file.read(8) != MAGIC:
            self.file.close()
            raise RecordingError(f"{path}: not an MCAP recording (bad magic bytes)")
        self._scan()
        self._trust()

    # ------------------------------------------------------------------------------------- the scan
    def _read(self, pos: int, n: int) -> bytes:
        self.file.seek(pos)
        return self.file.read(n)

    def _skip(self, start: int, end: int | None, why: str) -> None:
        tail = f"to the end of the file ({self.size})" if end is None else f"to {end}"
        self.damage.append(f"{self.path}: damaged: bytes {start} {tail} skipped ({why})")

    def _scan(self) -> None:
        pos, in_data = 8, True
        while True:
            head = self._read(pos, 9)
            if len(head) == 0:
                self.truncated_problem = f"{self.path}: recording ends at byte {pos} without a footer (not finalised)"
                return
            if len(head) < 9:
                self.truncated_problem = f"{self.path}: recording cut inside a record header at byte {pos}"
                return
            opcode, length = struct.unpack("<BQ", head)
            end = pos + 9 + length
            if opcode == 0x06 or opcode not in KNOWN_OPCODES or end > self.size:
                chunk = self._as_chunk(pos, opcode, length)
                if chunk is not None:
                    if in_data:
                        self.units.append(chunk)
                    pos += 9 + chunk.length
                    continue
            if opcode not in KNOWN_OPCODES or end > self.size or opcode == 0x06:
                nxt = self.resync(pos + 1)
                if nxt is None and opcode in KNOWN_OPCODES and end > self.size:  # a record cut by the end
                    self._cut(pos, opcode, length, in_data)
                    return
                why = (f"unknown record opcode 0x{opcode:02x}" if opcode not in KNOWN_OPCODES else
                       f"record length {length} runs past the end" if end > self.size else "damaged chunk header")
                self._skip(pos, nxt, why)
                if nxt is None:
                    return
                pos = nxt
                continue
            try:
                in_data, done = self._record(pos, opcode, length, in_data)
            except RECORD_ERRORS as err:
                chunk = self._as_chunk(pos, opcode, length)  # a chunk whose opcode was damaged
                if chunk is not None:
                    if in_data:
                        self.units.append(chunk)
                    pos += 9 + chunk.length
                    continue
                nxt = self.resync(pos + 1)
                self._skip(pos, nxt, f"unreadable record (opcode 0x{opcode:02x}): {err}")
                if nxt is None:
                    return
                pos = nxt
                continue
            if done:
                return
            pos = end

    def _as_chunk(self, pos: int, opcode: int, length: int) -> Unit | None:
        """The chunk at `pos` when its header is consistent with its declared length, or with the length
        its own fields add up to (then the opcode or length field is what was damaged, and noted)."""
        body = self._read(pos + 9, 64)
        if opcode == 0x06 and pos + 9 + length <= self.size:
            header = chunk_header(body, length)
            if header is not None:
                return Unit(pos, length, header[0], True, True, header[1])
        try:
            clen = struct.unpack_from("<I", body, 28)[0]
            derived = 40 + clen + struct.unpack_from("<Q", body, 32 + clen)[0] if clen <= 8 else -1
        except struct.error:
            return None
        if derived < 0 or pos + 9 + derived > self.size:
            return None
        header = chunk_header(body, derived)
        if header is None:
            return None
        field_name = "opcode" if opcode != 0x06 else "length"
        self.damage.append(f"{self.path}: damaged: the chunk at byte {pos} has a damaged {field_name} field; "
                           "read by its own header")
        return Unit(pos, derived, header[0], True, True, header[1])

    def _cut(self, pos: int, opcode: int, length: int, in_data: bool) -> None:
        self.truncated_problem = (f"{self.path}: recording cut at byte {self.size} inside a record "
                                  f"(opcode 0x{opcode:02x}) starting at byte {pos}")
        if opcode == 0x06 and in_data:
            first = self._read(pos + 9, 16)
            if len(first) == 16:
                start, stop = struct.unpack("<QQ", first)
                self.units.append(Unit(pos, length, start, True, False, stop))

    def _record(self, pos: int, opcode: int, length: int, in_data: bool) -> tuple[bool, bool]:
        """Take one whole record; returns (still in the data section, file done)."""
        end = pos + 9 + length
        if opcode == 0x07:
            self._message_index(self._read(pos + 9, length), in_data)
        elif opcode == 0x05:
            cid, _seq, log_time = struct.unpack("<HIQ", self._read(pos + 9, 14))
            if in_data:
                self.units.append(Unit(pos, length, log_time, False, True, log_time, {cid}))
        elif opcode in (0x03, 0x04, 0x0C, 0x08, 0x0B):
            self._summary_record(opcode, self._read(pos + 9, length), in_data)
        elif opcode == 0x0F:
            return False, False
        elif opcode == 0x02:
            summary_start, _offsets, crc = struct.unpack("<QQI", self._read(pos + 9, 20))
            if self._read(end, 8) == MAGIC:
                self.finalised = True
                self._footer = (pos, summary_start, crc)
            else:
                self.truncated_problem = f"{self.path}: recording cut after its footer (closing magic missing)"
            return in_data, True
        return in_data, False

    def _message_index(self, body: bytes, in_data: bool) -> None:
        cid, rlen = struct.unpack_from("<HI", body, 0)
        unit = self.units[-1] if self.units and self.units[-1].is_chunk and in_data else None
        ok = rlen % 16 == 0 and 6 + rlen == len(body)
        if ok:
            pairs = np.frombuffer(body, dtype="<u8", count=rlen // 8, offset=6).reshape(-1, 2)
            if unit is not None and len(pairs):
                ok = bool((pairs[:, 0] >= unit.start_ns).all() and (pairs[:, 0] <= unit.end_ns).all())
        if unit is None:
            return
        unit.channel_ids.add(cid)
        if ok and len(pairs):
            c = unit.index_counts.setdefault(cid, [0, int(pairs[:, 0].min()), int(pairs[:, 0].max())])
            c[0] += len(pairs)
            c[1], c[2] = min(c[1], int(pairs[:, 0].min())), max(c[2], int(pairs[:, 0].max()))
        unit.index_ok &= ok

    def _summary_record(self, opcode: int, body: bytes, in_data: bool) -> None:
        if opcode == 0x03:
            s = parse_record(Schema, body)
            (self.schemas if in_data else self._summary_schemas)[s.id] = s
        elif opcode == 0x04:
            c = parse_record(Channel, body)
            (self.channels if in_data else self._summary_channels)[c.id] = c
        elif opcode == 0x0C:
            m = parse_record(Metadata, body)
            self.metadata.setdefault(m.name, {}).update(m.metadata)
        elif opcode == 0x08 and not in_data:
            ci = parse_record(ChunkIndex, body)
            self._chunk_indexes[ci.chunk_start_offset] = ci
        elif opcode == 0x0B and not in_data:
            self._statistics = parse_record(Statistics, body)

    def resync(self, start: int) -> int | None:
        """The next offset ≥ start of a chunk whose header is consistent, or of the data-end record."""
        pos = start
        while pos < self.size:
            window = self._read(pos, RESYNC_WINDOW + 64)
            if not window:
                return None
            found = [pos + i for opcode in RESYNC_OPCODES for i in _finds(window, opcode)
                     if self._plausible(pos + i, opcode, window[i:i + 73])]
            if found:
                return min(found)
            pos += RESYNC_WINDOW
        return None

    def _plausible(self, pos: int, opcode: int, head: bytes) -> bool:
        """A record that can only be what its opcode says: a consistent chunk header, a message index or
        metadata record whose fields add up to its length, or the data-end record before the summary."""
        if len(head) < 9:
            return False
        length = struct.unpack_from("<Q", head, 1)[0]
        if pos + 9 + length > self.size:
            return False
        if opcode == 0x06:
            return chunk_header(head[9:], length) is not None
        if opcode == 0x0F:
            return length == 4 and self._read(pos + 13, 1)[:1] in (b"\x02", b"\x03", b"\x04", b"\x08", b"\x0b",
                                                                  b"\x0c", b"\x0d", b"\x0e", b"\x0a")
        if opcode == 0x07:
            return length >= 6 and len(head) >= 15 and struct.unpack_from("<I", head, 11)[0] == length - 6 \
                and (length - 6) % 16 == 0
        if length > 1 << 24:
            return False
        try:
            parse_record(Metadata, self._read(pos + 9, length))
        except RECORD_ERRORS:
            return False
        return True

    # ------------------------------------------------------------------------------------- the trust
    def _trust(self) -> None:
        """Adopt the summary's schemas and channels and trust the indexes only when the summary's CRC
        holds and its chunk indexes and statistics agree with the message indexes in the data section."""
        summary_ok = self.finalised and not self.damage and self._summary_crc_ok()
        if summary_ok:
            for sid, s in self._summary_schemas.items():
                self.schemas.setdefault(sid, s)
            for cid, c in self._summary_channels.items():
                self.channels.setdefault(cid, c)
        self.index_trusted = summary_ok and self._indexes_agree()
        if self.finalised and not self.index_trusted and not self.damage:
            self.index_note = (f"{self.path}: its summary or message indexes are damaged or disagree with the "
                               "data; every chunk was read instead (nothing is lost by that)")

    def _summary_crc_ok(self) -> bool:
        if self._footer is None:
            return False
        pos, start, crc = self._footer
        if crc == 0 or not 8 <= start <= pos:
            return crc == 0 and 8 <= start <= pos
        return zlib.crc32(self._read(start, pos + 1 + 8 + 16 - start)) == crc

    def _indexes_agree(self) -> bool:
        chunks = [u for u in self.units if u.is_chunk]
        if len(chunks) != len(self.units) or self._statistics is None or len(self._chunk_indexes) != len(chunks):
            return False
        counts: dict[int, int] = {}
        for unit in chunks:
            ci = self._chunk_indexes.get(unit.offset)
            if ci is None or not unit.index_ok or set(ci.message_index_offsets) != unit.channel_ids \
                    or (ci.message_start_time, ci.message_end_time) != (unit.start_ns, unit.end_ns) \
                    or ci.chunk_length != 9 + unit.length:
                return False
            if not all(c in self.channels for c in unit.channel_ids):
                return False
            for cid, (n, _first, _last) in unit.index_counts.items():
                counts[cid] = counts.get(cid, 0) + n
        stats = self._statistics
        expected = {cid: n for cid, n in stats.channel_message_counts.items() if n}
        return sum(counts.values()) == stats.message_count and counts == expected

    def index_summary(self) -> dict[int, list[int]]:
        """Channel -> [messages, first, last log time] from the message indexes (only when trusted)."""
        out: dict[int, list[int]] = {}
        for unit in self.units:
            for cid, (n, first, last) in unit.index_counts.items():
                c = out.setdefault(cid, [0, first, last])
                c[0] += n
                c[1], c[2] = min(c[1], first), max(c[2], last)
        return out

    def reopened(self) -> RecordIndex:
        """This scan over a file handle of its own, for another reader of the same file (a replay reads its
        LiDAR packets, its camera frames and its clock's packets side by side): the file is not walked again
        unless it has changed since it was (a recording still being written is scanned afresh)."""
        file, identity = _opened(self.path)
        if identity != self._identity:
            file.close()
            return RecordIndex(self.path)
        twin = copy.copy(self)  # (the scan's units are shared: nothing changes them once made)
        twin.file = file
        # a reader adds the definitions it finds in a damaged chunk (`RecordingReader._definition`): its own
        twin.schemas, twin.channels = dict(self.schemas), dict(self.channels)
        return twin

    def close(self) -> None:
        self.file.close()


def _opened(path: Path) -> tuple[io.BufferedReader, tuple[int, int, int, int]]:
    """The file open for reading, and what tells its state apart: its size, modification time, inode and
    device (the size first)."""
    try:
        file = open(path, "rb")  # noqa: SIM115 - closed by the index's close()
    except OSError as err:
        raise RecordingError(f"{path}: cannot open recording: {err.strerror}") from None
    stat = os.fstat(file.fileno())
    return file, (stat.st_size, stat.st_mtime_ns, stat.st_ino, stat.st_dev)
