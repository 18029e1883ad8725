"""pcap / pcapng framing: the records of a capture, read with ``struct`` over a memory map.

A capture is never trusted further than its bytes show. A record whose header is not plausible (a length
beyond the snapshot length, an original length below the captured one, a fraction of a second above one
second, a time out of step with its neighbours) is damage, not the end of the file: reading resumes at
the next position where a chain of plausible records starts, and the skipped bytes are reported as
corruption. Only a plausible record that runs past the end of the file is a cut (truncation).
"""

from __future__ import annotations

import struct
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import PCAPNG_MAGIC, ImportFormatError, ImportReport

MAX_RECORD = 262_144  # the largest snapshot length tcpdump and Wireshark write
CHAIN = 3  # records that must follow one another plausibly for a resynchronisation to be believed
SEARCH_WINDOW = 1 << 16  # bytes examined per vectorised candidate search
TIME_SLACK_NS = 1_000_000_000  # a record may be this much older than the one before it
PCAPNG_BLOCKS = {1, 2, 3, 4, 5, 6, 7, 9, 10, 0x0A0D0D0A, 0x80000001}  # block types of the pcapng spec
_LE_BOM, _BE_BOM = b"\x4d\x3c\x2b\x1a", b"\x1a\x2b\x3c\x4d"


class CaptureError(ImportFormatError):
    """The file is not a readable pcap/pcapng capture."""


@dataclass
class Frame:
    stamp_ns: int
    linktype: int
    data: memoryview
    end: int  # byte offset just past the record, for progress
    start: int = 0  # byte offset of the record, for reporting it as damaged


MAX_STAMP_NS = (2**31 - 1) * 1_000_000_000  # ROS times hold int32 seconds: later stamps are damage


def steady_times(frames: Iterator[Frame], report: ImportReport) -> Iterator[Frame]:
    """Frames whose time fits their neighbours: a record more than a second off both the record before
    and the one after, while those two agree, has a damaged timestamp and is skipped as corruption (as is
    a time no ROS message can hold). The first record is judged by the two after it."""
    window: deque[Frame] = deque()
    prev: Frame | None = None  # the last frame passed on
    try:
        for frame in frames:
            if not 0 <= frame.stamp_ns <= MAX_STAMP_NS:
                report.corrupt_range(frame.start, frame.end)
                continue
            window.append(frame)
            if len(window) < (3 if prev is None else 2):
                continue
            cur, nxt = window[0].stamp_ns, window[1].stamp_ns
            if prev is None:  # the first record against the two after it
                damaged = abs(nxt - window[2].stamp_ns) <= TIME_SLACK_NS < abs(cur - nxt)
            else:
                damaged = abs(nxt - prev.stamp_ns) <= TIME_SLACK_NS < abs(cur - prev.stamp_ns)
            cur = window.popleft()
            if damaged:
                report.corrupt_range(cur.start, cur.end)
            else:
                prev = cur
                yield cur
    except Truncated:
        yield from window  # the records before a cut are kept, then the cut is reported
        raise
    yield from window  # the last records have no neighbour after them to disagree with


class Truncated(Exception):
    """A plausible record runs past the end of the file: the capture was cut there."""

    def __init__(self, offset: int) -> None:
        super().__init__(offset)
        self.offset = offset


def _u32_at(buf: memoryview, start: int, count: int, endian: str) -> np.ndarray:
    """The 32-bit word starting at each of `count` byte offsets from `start` (offsets, not words)."""
    b = np.frombuffer(buf, np.uint8, count=count + 3, offset=start).astype(np.uint32)
    if endian == "<":
        return b[:-3] | (b[1:-2] << 8) | (b[2:-1] << 16) | (b[3:] << 24)
    return (b[:-3] << 24) | (b[1:-2] << 16) | (b[2:-1] << 8) | b[3:]


class PcapFraming:
    """Records of a classic pcap file (all four magic variants)."""

    def __init__(self, mm: memoryview, path: Path, report: ImportReport) -> None:
        self.mm, self.path, self.report, self.n = mm, path, report, len(mm)
        magic = bytes(mm[:4])
        self.endian = "<" if magic in (b"\xd4\xc3\xb2\xa1", b"\x4d\x3c\xb2\xa1") else ">"
        self.scale = 1 if magic in (b"\x4d\x3c\xb2\xa1", b"\xa1\xb2\x3c\x4d") else 1000
        self.frac_limit = 1_000_000_000 if self.scale == 1 else 1_000_000
        self.rec = struct.Struct(self.endian + "IIII")
        if self.n < 24:
            raise Truncated(self.n)
        snaplen, linktype = struct.unpack_from(self.endian + "II", mm, 16)
        self.linktype = linktype & 0x0FFFFFFF
        self.limit = snaplen if 0 < snaplen <= MAX_RECORD else MAX_RECORD

    def _header(self, pos: int) -> tuple[int, int] | None:
        """(stamp ns, captured length) of a plausible record header at `pos`, else None."""
        if pos + 16 > self.n:
            return None
        sec, frac, incl, orig = self.rec.unpack_from(self.mm, pos)
        if frac >= self.frac_limit or incl == 0 or incl > self.limit or not incl <= orig <= MAX_RECORD:
            return None
        return sec * 1_000_000_000 + frac * self.scale, incl

    def _chain(self, pos: int, prev_ns: int | None) -> bool:
        """True when CHAIN plausible records in time order start at `pos` (or fewer that end the file)."""
        for _ in range(CHAIN):
            head = self._header(pos)
            if head is None:
                return False
            stamp, incl = head
            if prev_ns is not None and not prev_ns - TIME_SLACK_NS <= stamp <= prev_ns + 3600 * 10**9:
                return False
            pos, prev_ns = pos + 16 + incl, stamp
            if pos == self.n:
                return True
            if pos > self.n:
                return False
        return True

    def resync(self, start: int, prev_ns: int | None) -> int | None:
        """The first position ≥ start where a chain of records begins; a chain that follows the last good
        record in time is preferred, then any chain (the last good time may itself be damaged)."""
        for anchor in ((prev_ns, None) if prev_ns is not None else (None,)):
            pos = start
            while pos + 16 <= self.n:
                count = min(SEARCH_WINDOW, self.n - 16 - pos + 1)
                frac = _u32_at(self.mm, pos + 4, count, self.endian)
                incl = _u32_at(self.mm, pos + 8, count, self.endian)
                orig = _u32_at(self.mm, pos + 12, count, self.endian)
                ok = (frac < self.frac_limit) & (incl > 0) & (incl <= self.limit)
                ok &= (incl <= orig) & (orig <= MAX_RECORD)
                for i in np.flatnonzero(ok).tolist():
                    if self._chain(pos + i, anchor):
                        return pos + i
                pos += count
        return None

    def frames(self) -> Iterator[Frame]:
        pos, prev = 24, None
        while pos < self.n:
            head = self._header(pos)
            if head is not None:
                stamp, incl = head
                end = pos + 16 + incl
                if end <= self.n:
                    yield Frame(stamp, self.linktype, self.mm[pos + 16 : end], end, pos)
                    pos, prev = end, stamp
                    continue
            elif pos + 16 > self.n:
                raise Truncated(pos)  # a partial record header at the very end
            nxt = self.resync(pos + 1, prev)
            if nxt is None:
                if head is not None:
                    raise Truncated(pos)  # a plausible record cut by the end of the file
                self.report.corrupt_range(pos, self.n)
                return
            self.report.corrupt_range(pos, nxt)
            pos = nxt


class PcapngFraming:
    """Blocks of a pcapng file: sections, interfaces and packet blocks."""

    def __init__(self, mm: memoryview, path: Path, report: ImportReport) -> None:
        self.mm, self.path, self.report, self.n = mm, path, report, len(mm)
        self.endian = "<"
        self.ifaces: list[tuple[int, int]] = []  # (linktype, time units per second) per interface

    def _block(self, pos: int, endian: str) -> tuple[int, int] | None:
        """(type, length) of a plausible block at `pos`: known type, aligned length, matching trailer."""
        if pos + 12 > self.n:
            return None
        btype, blen = struct.unpack_from(endian + "II", self.mm, pos)
        if btype not in PCAPNG_BLOCKS or blen < 12 or blen % 4 or pos + blen > self.n:
            return None
        if struct.unpack_from(endian + "I", self.mm, pos + blen - 4)[0] != blen:
            return None
        return btype, blen

    def resync(self, bad: int) -> int | None:
        """The next position after the damaged block at `bad`, in its 4-byte alignment (every block length
        is a multiple of 4), where a plausible block starts."""
        pos = bad + 4
        while pos + 12 <= self.n:
            count = min(SEARCH_WINDOW, self.n - 12 - pos + 1)
            words = _u32_at(self.mm, pos, count, self.endian)[::4]
            for k in np.flatnonzero(np.isin(words, list(PCAPNG_BLOCKS))).tolist():
                if self._block(pos + 4 * k, self.endian) is not None:
                    return pos + 4 * k
            pos += 4 * len(words)
        return None

    def frames(self) -> Iterator[Frame]:
        pos = 0
        while pos < self.n:
            if pos + 12 > self.n:
                raise Truncated(pos)
            section = bytes(self.mm[pos : pos + 4]) == PCAPNG_MAGIC
            block = self._section(pos) if section else self._block(pos, self.endian)
            if block is None:
                nxt = self.resync(pos)
                if nxt is None and self._runs_past_end(pos):
                    raise Truncated(pos)
                self.report.corrupt_range(pos, self.n if nxt is None else nxt)
                if nxt is None:
                    return
                pos = nxt
                continue
            btype, blen = block
            body = self.mm[pos + 8 : pos + blen - 4]
            if btype == 1:
                self._interface(body)
            elif btype in (6, 2):
                frame = self._packet(btype, body, pos, blen)
                if frame is not None:
                    yield frame
            pos += blen

    def _runs_past_end(self, pos: int) -> bool:
        """A known block type whose declared length runs past the end of the file: a cut (unless the file
        ends with the trailer of a block that started here, whose length field is what was damaged)."""
        btype, blen = struct.unpack_from(self.endian + "II", self.mm, pos)
        whole = self.n - pos >= 12 and struct.unpack_from(self.endian + "I", self.mm, self.n - 4)[0] == self.n - pos
        return btype in PCAPNG_BLOCKS and blen >= 12 and blen % 4 == 0 and pos + blen > self.n and not whole

    def _section(self, pos: int) -> tuple[int, int] | None:
        """A section header: its byte-order magic sets the endianness; a damaged one is tried both ways."""
        bom = bytes(self.mm[pos + 8 : pos + 12])
        order = ["<"] if bom == _LE_BOM else [">"] if bom == _BE_BOM else ["<", ">"]
        for endian in order:
            block = self._block(pos, endian)
            if block is not None:
                if bom not in (_LE_BOM, _BE_BOM):
                    self.report.problems.append(
                        f"{self.path}: pcapng section header at byte {pos} has a bad byte-order magic; "
                        f"read as {'little' if endian == '<' else 'big'}-endian")
                    self.report.damaged = True
                self.endian, self.ifaces = endian, []
                return block
        return None

    def _interface(self, body: memoryview) -> None:
        if len(body) < 8:
            self.ifaces.append((-1, 1_000_000))
            return
        linktype = struct.unpack_from(self.endian + "H", body, 0)[0]
        units, opt = 1_000_000, 8
        while opt + 4 <= len(body):
            code, olen = struct.unpack_from(self.endian + "HH", body, opt)
            if code == 0:
                break
            if code == 9 and olen >= 1 and opt + 4 < len(body):
                r = body[opt + 4]
                units = 2 ** (r & 0x7F) if r & 0x80 else 10 ** min(r, 18)
            opt += 4 + olen + (-olen % 4)
        self.ifaces.append((linktype, max(units, 1)))

    def _packet(self, btype: int, body: memoryview, pos: int, blen: int) -> Frame | None:
        if len(body) < 20:
            self.report.corrupt_range(pos, pos + blen)
            return None
        if btype == 6:
            iface, hi, lo, caplen = struct.unpack_from(self.endian + "IIII", body, 0)
        else:
            iface, _drops, hi, lo, caplen = struct.unpack_from(self.endian + "HHIII", body, 0)
        if iface >= len(self.ifaces) or caplen > len(body) - 20:
            self.report.corrupt_range(pos, pos + blen)
            if iface >= len(self.ifaces):
                self.report.ignore("unknown_interface")
            return None
        linktype, units = self.ifaces[iface]
        ticks = (hi << 32) | lo
        return Frame(ticks * 1_000_000_000 // units, linktype, body[20 : 20 + caplen], pos + blen, pos)
