"""Import Velodyne traffic from pcap / pcapng captures (VeloView, tcpdump, Wireshark) into a recording.

Both capture formats are parsed here with ``struct`` rather than dpkt so a file cut mid-record keeps every
packet before the cut and the warning can name the exact byte offset.
"""

from __future__ import annotations

import mmap
import os
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..recording import META_LIDAR_MODEL, META_SOURCE, METADATA_NAME, RecordingWriter
from ..velodyne.packet import PACKET_SIZE, POSITION_PACKET_SIZE
from . import PCAP_MAGICS, PCAPNG_MAGIC, ImportFormatError, ImportReport

MAX_SCAN_NS = 500_000_000
_LINK_ETHERNET, _LINK_NULL, _LINK_RAW, _LINK_SLL, _LINK_SLL2 = 1, 0, 101, 113, 276
_RAW_LINKS = {_LINK_RAW, 12, 14, 228}  # LINKTYPE_RAW and the BSD / IPv4-only raw variants


class CaptureError(ImportFormatError):
    """The file is not a readable pcap/pcapng capture."""


@dataclass
class UdpPacket:
    stamp_ns: int
    src_ip: str
    dst_port: int
    payload: bytes


@dataclass
class _Frame:
    stamp_ns: int
    linktype: int
    data: memoryview
    end: int  # byte offset just past the record, for progress


class _Truncated(Exception):
    def __init__(self, offset: int) -> None:
        self.offset = offset


def _pcap_frames(mm: memoryview, path: Path) -> Iterator[_Frame]:
    magic = bytes(mm[:4])
    endian = "<" if magic in (b"\xd4\xc3\xb2\xa1", b"\x4d\x3c\xb2\xa1") else ">"
    scale = 1 if magic in (b"\x4d\x3c\xb2\xa1", b"\xa1\xb2\x3c\x4d") else 1000
    if len(mm) < 24:
        raise _Truncated(len(mm))
    linktype = struct.unpack_from(endian + "I", mm, 20)[0] & 0x0FFFFFFF
    rec = struct.Struct(endian + "IIII")
    pos, n = 24, len(mm)
    while pos < n:
        if pos + 16 > n:
            raise _Truncated(pos)
        sec, frac, incl, _orig = rec.unpack_from(mm, pos)
        if pos + 16 + incl > n:
            raise _Truncated(pos)
        yield _Frame(
            sec * 1_000_000_000 + frac * scale, linktype, mm[pos + 16 : pos + 16 + incl], pos + 16 + incl
        )
        pos += 16 + incl


def _pcapng_frames(mm: memoryview, path: Path) -> Iterator[_Frame]:
    pos, n, endian = 0, len(mm), "<"
    ifaces: list[tuple[int, int, int]] = []  # (linktype, units per second, ...) per interface
    while pos < n:
        if pos + 12 > n:
            raise _Truncated(pos)
        if bytes(mm[pos : pos + 4]) == PCAPNG_MAGIC:
            bom = bytes(mm[pos + 8 : pos + 12])
            endian = "<" if bom == b"\x4d\x3c\x2b\x1a" else ">"
            if bom not in (b"\x4d\x3c\x2b\x1a", b"\x1a\x2b\x3c\x4d"):
                raise CaptureError(f"{path}: pcapng section header at byte {pos} has a bad byte-order magic")
            ifaces = []
        btype, blen = struct.unpack_from(endian + "II", mm, pos)
        if blen < 12 or blen % 4:
            raise CaptureError(f"{path}: corrupt pcapng block at byte {pos} (length {blen})")
        if pos + blen > n:
            raise _Truncated(pos)
        body = mm[pos + 8 : pos + blen - 4]
        if btype == 1:  # interface description
            linktype = struct.unpack_from(endian + "H", body, 0)[0]
            units = 1_000_000
            opt = 8
            while opt + 4 <= len(body):
                code, olen = struct.unpack_from(endian + "HH", body, opt)
                if code == 0:
                    break
                if code == 9 and olen >= 1:
                    r = body[opt + 4]
                    units = 2 ** (r & 0x7F) if r & 0x80 else 10**r
                opt += 4 + olen + (-olen % 4)
            ifaces.append((linktype, units, 0))
        elif btype in (6, 2):  # enhanced packet / obsolete packet block
            if btype == 6:
                iface, hi, lo, caplen = struct.unpack_from(endian + "IIII", body, 0)
            else:
                iface, _drops, hi, lo, caplen = struct.unpack_from(endian + "HHIII", body, 0)
            if iface >= len(ifaces):
                raise CaptureError(f"{path}: packet block at byte {pos} names unknown interface {iface}")
            linktype, units, _ = ifaces[iface]
            ticks = (hi << 32) | lo
            yield _Frame(ticks * 1_000_000_000 // units, linktype, body[20 : 20 + caplen], pos + blen)
        pos += blen


def _ipv4_of(frame: _Frame) -> memoryview | None:
    """The IPv4 datagram inside a link-layer frame, or None for anything else."""
    d, lt = frame.data, frame.linktype
    if lt == _LINK_ETHERNET:
        off = 12
        etype = struct.unpack_from(">H", d, off)[0] if len(d) >= 14 else 0
        while etype in (0x8100, 0x88A8, 0x9100) and len(d) >= off + 6:
            off += 4
            etype = struct.unpack_from(">H", d, off)[0]
        return d[off + 2 :] if etype == 0x0800 else None
    if lt == _LINK_SLL:
        return d[16:] if len(d) >= 16 and struct.unpack_from(">H", d, 14)[0] == 0x0800 else None
    if lt == _LINK_SLL2:
        return d[20:] if len(d) >= 20 and struct.unpack_from(">H", d, 0)[0] == 0x0800 else None
    if lt in _RAW_LINKS:
        return d if len(d) and d[0] >> 4 == 4 else None
    if lt == _LINK_NULL:
        return d[4:] if len(d) >= 4 and d[0] >> 4 != 4 and 2 in (d[0], d[3]) else None
    return None


def iter_udp(
    path: str | os.PathLike[str],
    report: ImportReport | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Iterator[UdpPacket]:
    """Every IPv4/UDP packet of a capture; non-UDP traffic is counted in ``report.ignored``."""
    path = Path(path)
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as err:
        raise CaptureError(f"{path}: cannot open capture: {err.strerror}") from None
    with f:
        size = os.fstat(f.fileno()).st_size
        if size < 4:
            raise CaptureError(f"{path}: not a pcap/pcapng capture (file has {size} bytes)")
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            view = memoryview(mm)
            try:
                magic = bytes(view[:4])
                if magic in PCAP_MAGICS:
                    frames = _pcap_frames(view, path)
                elif magic == PCAPNG_MAGIC:
                    frames = _pcapng_frames(view, path)
                else:
                    raise CaptureError(f"{path}: not a pcap/pcapng capture (first bytes {magic.hex()})")
                yield from _udp_of(frames, report, progress, size)
            except _Truncated as cut:
                if report is not None:
                    report.truncated = True
                    report.problems.append(
                        f"{path}: capture cut inside a record at byte {cut.offset} "
                        f"of {size}; kept every packet before it"
                    )
            finally:
                del view


def _udp_of(
    frames: Iterator[_Frame],
    report: ImportReport | None,
    progress: Callable[[int, int], None] | None,
    size: int,
) -> Iterator[UdpPacket]:
    count = 0
    for fr in frames:
        count += 1
        if progress is not None and count % 4096 == 0:
            progress(fr.end, size)
        ip = _ipv4_of(fr)
        if ip is None or len(ip) < 20:
            if report is not None:
                report.ignore("not_ipv4")
            continue
        ihl = (ip[0] & 0x0F) * 4
        total = struct.unpack_from(">H", ip, 2)[0]
        flags_frag = struct.unpack_from(">H", ip, 6)[0]
        if ip[9] != 17:
            if report is not None:
                report.ignore("not_udp")
            continue
        if flags_frag & 0x3FFF:
            if report is not None:
                report.ignore("ip_fragment")
            continue
        udp = ip[ihl : min(total, len(ip))]
        if len(udp) < 8:
            if report is not None:
                report.ignore("short_udp")
            continue
        _sport, dport, ulen = struct.unpack_from(">HHH", udp, 0)
        src = ".".join(str(b) for b in ip[12:16])
        yield UdpPacket(fr.stamp_ns, src, dport, bytes(udp[8 : max(ulen, 8)]))


def velodyne_packets(
    path: str | os.PathLike[str], report: ImportReport, *, data_port: int = 2368, position_port: int = 8308,
    progress: Callable[[int, int], None] | None = None,
) -> Iterator[tuple[str, memoryview, int]]:
    """("data" | "position", payload, capture stamp ns) for each Velodyne packet of a capture; packets on
    those ports with the wrong size, and other ports, are counted in `report.ignored`."""
    for pkt in iter_udp(path, report, progress):
        n = len(pkt.payload)
        if pkt.dst_port == data_port and n == PACKET_SIZE:
            yield "data", pkt.payload, pkt.stamp_ns
        elif pkt.dst_port == position_port and n == POSITION_PACKET_SIZE:
            yield "position", pkt.payload, pkt.stamp_ns
        elif pkt.dst_port in (data_port, position_port):
            report.ignore("wrong_size")
        else:
            report.ignore("other_port")


def read_capture(path: str | os.PathLike[str], *, data_port: int = 2368, position_port: int = 8308
                 ) -> tuple[np.ndarray, np.ndarray, list[tuple[bytes, int]]]:
    """A whole (small) capture in memory: data packets (N, 1206) uint8, their stamps (N,) float64 s, and the
    position packets as (payload, stamp ns). For tests and tools; long captures go through `velodyne_packets`."""
    report = ImportReport(str(path), "")
    data, stamps, positions = [], [], []
    for kind, payload, stamp_ns in velodyne_packets(path, report, data_port=data_port, position_port=position_port):
        if kind == "data":
            data.append(bytes(payload))
            stamps.append(stamp_ns)
        else:
            positions.append((bytes(payload), stamp_ns))
    raw = np.frombuffer(b"".join(data), np.uint8).reshape(-1, PACKET_SIZE).copy()
    return raw, np.asarray(stamps, np.float64) * 1e-9, positions


def import_capture(
    path: str | os.PathLike[str],
    out_mcap: str | os.PathLike[str],
    *,
    model: str | None = None,
    data_port: int = 2368,
    position_port: int = 8308,
    progress: Callable[[int, int], None] | None = None,
    chunk_size: int = 1 << 20,
) -> ImportReport:
    """Write the Velodyne data (one VelodyneScan per rotation) and position packets of a capture."""
    path = Path(path)
    report = ImportReport(str(path), str(out_mcap))
    meta = {META_SOURCE: path.name, "importer": "litmap.recorder.imports.pcap"}
    if model:
        meta[META_LIDAR_MODEL] = model
    with open(path, "rb") as f:  # fail with our one-line error before creating the output
        if f.read(4) not in PCAP_MAGICS | {PCAPNG_MAGIC}:
            raise CaptureError(f"{path}: not a pcap/pcapng capture")
    with RecordingWriter(out_mcap, metadata=meta, chunk_size=chunk_size) as writer:
        packets: list[bytes] = []
        stamps: list[int] = []
        last_az = -1

        def flush() -> None:
            if packets:
                arr = np.frombuffer(b"".join(packets), np.uint8).reshape(-1, PACKET_SIZE)
                writer.write_velodyne_scan(arr, np.array(stamps, np.int64))
                report.scans += 1
                packets.clear()
                stamps.clear()

        for kind, payload, stamp_ns in velodyne_packets(
                path, report, data_port=data_port, position_port=position_port, progress=progress):
            if kind == "data":
                az = payload[2] | (payload[3] << 8)
                if packets and (az < last_az or stamp_ns - stamps[0] > MAX_SCAN_NS):
                    flush()
                last_az = az
                packets.append(payload)
                stamps.append(stamp_ns)
                report.data_packets += 1
            else:
                writer.write_position_packet(payload, stamp_ns)
                report.position_packets += 1
        flush()
        writer.add_metadata(METADATA_NAME + "_import", report.as_metadata())
    if progress is not None:
        progress(1, 1)
    return report
