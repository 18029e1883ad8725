"""pcap/pcapng import against the real VeloView captures, checked packet by packet with dpkt."""

from __future__ import annotations

import struct
from pathlib import Path

import dpkt
import numpy as np
import pytest

from recorder.imports import ImportFormatError, import_recording
from recorder.imports.pcap import CaptureError, import_capture
from recorder.recording import RecordingReader

VLP16 = "velodyne/vlp-16-test-90deg-1-50-frames.pcap"
HDL32 = "velodyne/monterey-first-100-packets.pcap"


def _dpkt_udp(path: Path) -> tuple[list[tuple[int, bytes]], list[tuple[int, bytes]]]:
    """(stamp µs, payload) of data (port 2368) and position (port 8308) packets, read by dpkt directly."""
    data, pos = [], []
    with open(path, "rb") as f:
        for ts, buf in dpkt.pcap.Reader(f):
            ip = dpkt.ethernet.Ethernet(buf).data
            if isinstance(ip, dpkt.ip.IP) and isinstance(ip.data, dpkt.udp.UDP):
                us = round(ts * 1e6)
                if ip.data.dport == 2368 and len(ip.data.data) == 1206:
                    data.append((us, bytes(ip.data.data)))
                elif ip.data.dport == 8308 and len(ip.data.data) == 512:
                    pos.append((us, bytes(ip.data.data)))
    return data, pos


def _check(out: Path, data: list[tuple[int, bytes]], pos: list[tuple[int, bytes]]) -> None:
    """Payloads byte-identical and stamps identical to the µs."""
    with RecordingReader(out) as r:
        packets, stamps = r.velodyne_packets()
        assert packets.shape == (len(data), 1206)
        assert [p.tobytes() for p in packets] == [d for _, d in data]
        assert np.array_equal(stamps // 1000, np.array([t for t, _ in data]))
        assert np.all(stamps % 1000 == 0)
        got_pos = list(r.position_packets())
        assert [d for d, _ in got_pos] == [d for _, d in pos]
        assert [t // 1000 for _, t in got_pos] == [t for t, _ in pos]


def _check_rotations(out: Path) -> None:
    with RecordingReader(out) as r:
        for packets, stamps, log_time in r.velodyne_messages():
            az = packets[:, 2].astype(np.int64) | (packets[:, 3].astype(np.int64) << 8)
            assert np.all(np.diff(az) >= 0)  # one rotation per message: azimuth never wraps inside
            assert stamps[-1] - stamps[0] <= 500_000_000 and log_time == stamps[-1]


@pytest.mark.parametrize(("name", "n_data", "n_pos"), [(VLP16, 1902, 367), (HDL32, 2702, 299)])
def test_real_pcap(shared_data: Path, tmp_path: Path, name: str, n_data: int, n_pos: int) -> None:
    src = shared_data / name
    out = tmp_path / "out.mcap"
    report = import_capture(src, out, model="VLP-16" if name == VLP16 else "HDL-32E")
    assert (report.data_packets, report.position_packets) == (n_data, n_pos)
    assert not report.truncated and report.problems == [] and report.ignored == {}
    data, pos = _dpkt_udp(src)
    assert (len(data), len(pos)) == (n_data, n_pos)
    _check(out, data, pos)
    _check_rotations(out)
    with RecordingReader(out) as r:
        meta = r.metadata()["litmap"]
        assert meta["source"] == src.name and meta["lidar_model"] == (
            "VLP-16" if name == VLP16 else "HDL-32E"
        )
        assert r.summary().topics["/velodyne_packets"].message_count == report.scans
    # VLP-16 at ~10 Hz over 2.52 s: 25 or 26 rotation messages (partial first/last)
    if name == VLP16:
        assert 20 <= report.scans <= 60


def _to_pcapng(src: Path, dst: Path, *, nanoseconds: bool) -> None:
    """Rewrite a pcap with dpkt's pcapng writer; ``nanoseconds`` sets if_tsresol=9 and ns ticks."""
    with open(src, "rb") as f, open(dst, "wb") as g:
        if not nanoseconds:
            w = dpkt.pcapng.Writer(g)
            for ts, buf in dpkt.pcap.Reader(f):
                w.writepkt(buf, ts=ts)
            return
        opts = [dpkt.pcapng.PcapngOptionLE(code=9, data=b"\x09"), dpkt.pcapng.PcapngOptionLE(code=0)]
        w = dpkt.pcapng.Writer(
            g, idb=dpkt.pcapng.InterfaceDescriptionBlockLE(snaplen=65535, linktype=1, opts=opts)
        )
        for ts, buf in dpkt.pcap.Reader(f):
            ticks = round(ts * 1e6) * 1000
            w.writepkt(
                dpkt.pcapng.EnhancedPacketBlockLE(
                    pkt_data=buf,
                    caplen=len(buf),
                    pkt_len=len(buf),
                    ts_high=ticks >> 32,
                    ts_low=ticks & 0xFFFFFFFF,
                )
            )


@pytest.mark.parametrize("nanoseconds", [False, True])
def test_pcapng_same_packets(shared_data: Path, tmp_path: Path, nanoseconds: bool) -> None:
    src = shared_data / VLP16
    ng = tmp_path / "vlp16.pcapng"
    _to_pcapng(src, ng, nanoseconds=nanoseconds)
    report = import_recording(ng, tmp_path / "ng.mcap")
    assert (report.data_packets, report.position_packets) == (1902, 367)
    data, pos = _dpkt_udp(src)
    _check(tmp_path / "ng.mcap", data, pos)


def test_big_endian_and_nanosecond_pcap(shared_data: Path, tmp_path: Path) -> None:
    """The classic format's other three variants, written here from the real capture."""
    src = shared_data / HDL32
    data, pos = _dpkt_udp(src)
    with open(src, "rb") as f:
        frames = list(dpkt.pcap.Reader(f))
    for magic, endian, ns in ((0xA1B2C3D4, ">", False), (0xA1B23C4D, ">", True), (0xA1B23C4D, "<", True)):
        raw = bytearray(struct.pack(endian + "IHHiIII", magic, 2, 4, 0, 0, 65535, 1))
        for ts, buf in frames:
            us = round(ts * 1e6)
            frac = (us % 10**6) * 1000 if ns else us % 10**6
            raw += struct.pack(endian + "IIII", us // 10**6, frac, len(buf), len(buf)) + buf
        p = tmp_path / "v.pcap"
        p.write_bytes(bytes(raw))
        rep = import_capture(p, tmp_path / "v.mcap")
        assert (rep.data_packets, rep.position_packets) == (2702, 299)
        _check(tmp_path / "v.mcap", data, pos)


def test_cut_capture_keeps_packets_before_cut(shared_data: Path, tmp_path: Path) -> None:
    src = shared_data / VLP16
    blob = src.read_bytes()
    data, pos = _dpkt_udp(src)
    # find the byte offset of the 1000th record, then cut 300 bytes into it
    off, n = 24, 0
    while n < 1000:
        off += 16 + struct.unpack_from("<I", blob, off + 8)[0]
        n += 1
    cut = tmp_path / "cut.pcap"
    cut.write_bytes(blob[: off + 300])
    report = import_capture(cut, tmp_path / "cut.mcap")
    assert report.truncated
    assert (
        len(report.problems) == 1 and str(cut) in report.problems[0] and f"byte {off}" in report.problems[0]
    )
    with open(src, "rb") as f:
        first = [
            (round(ts * 1e6), buf) for _, (ts, buf) in zip(range(1000), dpkt.pcap.Reader(f), strict=False)
        ]
    n_data = sum(1 for _, b in first if len(b) == 14 + 20 + 8 + 1206)
    n_pos = sum(1 for _, b in first if len(b) == 14 + 20 + 8 + 512)
    assert (report.data_packets, report.position_packets) == (n_data, n_pos)
    assert n_data + n_pos == 1000
    _check(tmp_path / "cut.mcap", data[:n_data], pos[:n_pos])


def test_not_a_capture(tmp_path: Path) -> None:
    bad = tmp_path / "notes.pcap"
    bad.write_text("this is a text file, not a packet capture\n")
    with pytest.raises(CaptureError) as ei:
        import_capture(bad, tmp_path / "x.mcap")
    msg = str(ei.value)
    assert str(bad) in msg and "\n" not in msg
    with pytest.raises(ImportFormatError) as ei2:
        import_recording(bad, tmp_path / "x.mcap")
    assert str(bad) in str(ei2.value) and "\n" not in str(ei2.value)
    assert not (tmp_path / "x.mcap").exists()


def _sll(buf: bytes) -> bytes:
    return struct.pack(">HHH8sH", 0, 1, 6, buf[6:12] + b"\0\0", 0x0800) + buf[14:]


def _sll2(buf: bytes) -> bytes:
    return struct.pack(">HHIHBB8s", 0x0800, 0, 2, 1, 0, 6, buf[6:12] + b"\0\0") + buf[14:]


@pytest.mark.parametrize(
    ("linktype", "wrap"),
    [
        (1, lambda b: b[:12] + b"\x81\x00\x00\x05" + b[12:]),  # 802.1Q VLAN
        (1, lambda b: b[:12] + b"\x88\xa8\x00\x07\x81\x00\x00\x05" + b[12:]),  # QinQ
        (113, _sll),
        (276, _sll2),
        (101, lambda b: b[14:]),
    ],
)
def test_link_types(shared_data: Path, tmp_path: Path, linktype: int, wrap) -> None:  # noqa: ANN001
    src = shared_data / VLP16
    data, pos = _dpkt_udp(src)
    raw = bytearray(struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, linktype))
    arp = b"\xff" * 12 + b"\x08\x06" + b"\0" * 28
    with open(src, "rb") as f:
        for ts, buf in dpkt.pcap.Reader(f):
            us = round(ts * 1e6)
            for frame in (wrap(buf),) if linktype != 1 else (wrap(buf), wrap(arp)[:42]):
                raw += struct.pack("<IIII", us // 10**6, us % 10**6, len(frame), len(frame)) + frame
    p = tmp_path / "l.pcap"
    p.write_bytes(bytes(raw))
    rep = import_capture(p, tmp_path / "l.mcap")
    assert (rep.data_packets, rep.position_packets) == (1902, 367)
    assert rep.ignored == ({"not_ipv4": 2269} if linktype == 1 else {})
    _check(tmp_path / "l.mcap", data, pos)
