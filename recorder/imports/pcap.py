"""Import Velodyne traffic from pcap / pcapng captures (VeloView, tcpdump, Wireshark) into a recording.

Both capture formats are framed by `capture` with ``struct`` rather than dpkt, so a file cut mid-record
keeps every packet before the cut, damage inside the file is skipped to the next intact record, and the
warnings name exact byte offsets.
"""

from __future__ import annotations

import mmap
import os
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..recording import INVALID_TOPIC, META_LIDAR_MODEL, META_SOURCE, METADATA_NAME, RecordingWriter
from ..velodyne.packet import PACKET_SIZE, POSITION_PACKET_SIZE, valid_packets
from . import PCAP_MAGICS, PCAPNG_MAGIC, ImportReport, NothingImportedError
from .capture import CaptureError, Frame, PcapFraming, PcapngFraming, Truncated, steady_times

__all__ = ["CaptureError", "UdpPacket", "import_capture", "iter_udp", "read_capture", "velodyne_packets"]

MAX_SCAN_NS = 500_000_000
_LINK_ETHERNET, _LINK_NULL, _LINK_RAW, _LINK_SLL, _LINK_SLL2 = 1, 0, 101, 113, 276
_RAW_LINKS = {_LINK_RAW, 12, 14, 228}  # LINKTYPE_RAW and the BSD / IPv4-only raw variants
LINK_TYPES = {_LINK_ETHERNET, _LINK_NULL, _LINK_SLL, _LINK_SLL2, *_RAW_LINKS}  # what `_ipv4_of` reads
MAX_PORTS = 8  # other destination ports remembered for the "nothing imported" message


@dataclass
class UdpPacket:
    stamp_ns: int
    src_ip: str
    dst_port: int
    payload: bytes


def _ipv4_of(frame: Frame) -> memoryview | None:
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
    """Every IPv4/UDP packet of a capture; other traffic, damage and a cut are recorded in ``report``."""
    path = Path(path)
    report = report if report is not None else ImportReport(str(path), "")
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as err:
        raise CaptureError(f"{path}: cannot open capture: {err.strerror}") from None
    with f:
        size = os.fstat(f.fileno()).st_size
        magic = f.read(4)
        if size < 4 or (magic not in PCAP_MAGICS and magic != PCAPNG_MAGIC):
            raise CaptureError(f"{path}: not a pcap/pcapng capture (first bytes {magic.hex() or 'none'})")
        mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        view = memoryview(mm)
        frames: Iterator[Frame] | None = None
        try:
            framing = PcapFraming(view, path, report) if magic in PCAP_MAGICS else PcapngFraming(view, path, report)
            frames = framing.frames()
            yield from _udp_of(steady_times(frames, report), report, progress, size)
        except Truncated as cut:
            report.truncated = True
            report.problems.append(
                f"{path}: capture cut inside a record at byte {cut.offset} of {size}; kept every packet before it")
        finally:
            if frames is not None:
                frames.close()
            del frames
            message = report.corruption_message()
            if message and message not in report.problems:
                report.problems.append(message)
            try:
                view.release()
                mm.close()
            except BufferError:  # a view still referenced (say, by a traceback): the map closes when it goes
                pass


def _udp_of(
    frames: Iterator[Frame],
    report: ImportReport,
    progress: Callable[[int, int], None] | None,
    size: int,
) -> Iterator[UdpPacket]:
    count = 0
    for fr in frames:
        count += 1
        if progress is not None and count % 4096 == 0:
            progress(fr.end, size)
        if fr.linktype not in LINK_TYPES:
            report.ignore(f"link_type_{fr.linktype}")
            continue
        ip = _ipv4_of(fr)
        if ip is None or len(ip) < 20:
            report.ignore("not_ipv4")
            continue
        ihl = (ip[0] & 0x0F) * 4
        total = struct.unpack_from(">H", ip, 2)[0]
        flags_frag = struct.unpack_from(">H", ip, 6)[0]
        if ip[9] != 17:
            report.ignore("not_udp")
            continue
        if flags_frag & 0x3FFF:
            report.ignore("ip_fragment")
            continue
        udp = ip[ihl : min(total, len(ip))]
        if ihl < 20 or len(udp) < 8:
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
            if pkt.dst_port in report.ports or len(report.ports) < MAX_PORTS:
                report.ports[pkt.dst_port] = report.ports.get(pkt.dst_port, 0) + 1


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
        _write_capture(writer, path, report, data_port, position_port, progress)
    if progress is not None:
        progress(1, 1)
    if report.data_packets == 0 and report.position_packets == 0:
        Path(out_mcap).unlink(missing_ok=True)
        raise NothingImportedError(f"{path}: no Velodyne packets on UDP ports {data_port}/{position_port} "
                                   f"to import; found {report.found()}")
    return report


def _write_capture(writer: RecordingWriter, path: Path, report: ImportReport, data_port: int, position_port: int,
                   progress: Callable[[int, int], None] | None) -> None:
    """One VelodyneScan per rotation of valid packets, invalid ones apart on INVALID_TOPIC (as the recorder
    keeps them), every position packet, then the import's own metadata record (truncated, damaged and the
    skipped byte ranges: what a later `info` shows)."""
    scan = _RotationWriter(writer, report)
    batch: list[tuple[bytes, int]] = []
    for kind, payload, stamp_ns in velodyne_packets(
            path, report, data_port=data_port, position_port=position_port, progress=progress):
        if kind == "data":
            batch.append((bytes(payload), stamp_ns))
            if len(batch) >= VALIDATE_BATCH:
                scan.add(batch)
                batch = []
        else:
            writer.write_position_packet(payload, stamp_ns)
            report.position_packets += 1
    scan.add(batch)
    scan.flush()
    writer.add_metadata(METADATA_NAME + "_import", report.as_metadata())


VALIDATE_BATCH = 4096  # data packets validated together (numpy) before they are cut into rotations


class _RotationWriter:
    """Cuts valid packets into one VelodyneScan per rotation (azimuth wrap or MAX_SCAN_NS)."""

    def __init__(self, writer: RecordingWriter, report: ImportReport) -> None:
        self.writer, self.report = writer, report
        self.packets: list[bytes] = []
        self.stamps: list[int] = []
        self.last_az = -1

    def add(self, batch: list[tuple[bytes, int]]) -> None:
        if not batch:
            return
        raw = np.frombuffer(b"".join(p for p, _ in batch), np.uint8).reshape(-1, PACKET_SIZE)
        ok = valid_packets(raw)
        if not ok.all():
            bad = np.flatnonzero(~ok)
            self.writer.write_velodyne_scan(raw[bad], np.array([batch[i][1] for i in bad], np.int64),
                                            topic=INVALID_TOPIC)
            self.report.ignore("invalid_packet", len(bad))
        azimuth = (raw[:, 2].astype(np.int64) | (raw[:, 3].astype(np.int64) << 8)).tolist()
        for i in np.flatnonzero(ok).tolist():
            payload, stamp_ns = batch[i]
            az = azimuth[i]
            if self.packets and (az < self.last_az or stamp_ns - self.stamps[0] > MAX_SCAN_NS):
                self.flush()
            self.last_az = az
            self.packets.append(payload)
            self.stamps.append(stamp_ns)
            self.report.data_packets += 1

    def flush(self) -> None:
        if self.packets:
            arr = np.frombuffer(b"".join(self.packets), np.uint8).reshape(-1, PACKET_SIZE)
            self.writer.write_velodyne_scan(arr, np.array(self.stamps, np.int64))
            self.report.scans += 1
            self.packets.clear()
            self.stamps.clear()
