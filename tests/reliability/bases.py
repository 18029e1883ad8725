"""The small, intact inputs the mutants are made from: slices of the shared real captures (pcap, pcapng,
an import of it, a ROS 2 bag of its packets) and a recording laid out as the recorder lays it out, with
the simulator's packets, camera frames, position packets and diagnostics interleaved in small chunks."""

from __future__ import annotations

import struct
from pathlib import Path

import cv2
import dpkt
import numpy as np

from recorder.imports.pcap import import_capture, read_capture
from recorder.recording import (
    META_LIDAR_MODEL,
    META_RIG,
    META_SOURCE,
    DiagnosticStatus,
    RecordingReader,
    RecordingWriter,
)

VLP16 = "velodyne/vlp-16-test-90deg-1-50-frames.pcap"
RECORDS = 420  # of the real capture: ~350 data packets (about 4 rotations) and ~70 position packets


def small_pcap(shared: Path, out: Path, records: int = RECORDS) -> Path:
    """The first `records` records of the real VLP-16 capture, byte for byte."""
    blob = (shared / VLP16).read_bytes()
    pos = 24
    for _ in range(records):
        pos += 16 + struct.unpack_from("<I", blob, pos + 8)[0]
    path = out / "vlp16.pcap"
    path.write_bytes(blob[:pos])
    return path


def small_pcapng(pcap: Path, out: Path) -> Path:
    path = out / "vlp16.pcapng"
    with open(pcap, "rb") as f, open(path, "wb") as g:
        writer = dpkt.pcapng.Writer(g)
        for ts, buf in dpkt.pcap.Reader(f):
            writer.writepkt(buf, ts=ts)
    return path


def imported_mcap(pcap: Path, out: Path) -> Path:
    """The capture imported with small chunks, so damage hits one of many."""
    path = out / "vlp16-import.mcap"
    import_capture(pcap, path, model="VLP-16", chunk_size=16 * 1024)
    return path


def recorder_layout(sim_mcap: Path, pcap: Path, out: Path) -> Path:
    """A recording as `litmap record` writes one: ~0.1 s VelodyneScan slices of the simulator's packets,
    two small cameras at 10 fps, position packets and diagnostics, all interleaved in 32 kB chunks."""
    with RecordingReader(sim_mcap) as reader:
        packets, stamps = reader.velodyne_packets()
        meta = reader.metadata()["litmap"]
    _, _, positions = read_capture(pcap)
    t0 = int(stamps[0])
    path = out / "recorder-layout.mcap"
    rng = np.random.default_rng(7)
    meta = {META_SOURCE: "reliability base", META_LIDAR_MODEL: meta[META_LIDAR_MODEL], META_RIG: meta[META_RIG]}
    with RecordingWriter(path, chunk_size=32 * 1024, metadata=meta) as w:
        events: list[tuple[int, int, object]] = []
        for start in range(0, len(stamps), 75):
            events.append((int(stamps[min(start + 74, len(stamps) - 1)]), 0, (start, start + 75)))
        for i in range(int((int(stamps[-1]) - t0) / 1e8)):
            for cam in ("front", "rear"):
                events.append((t0 + i * 100_000_000 + (cam == "rear") * 3_000_000, 1, (cam, i)))
        for k, (data, _stamp) in enumerate(positions[:8]):
            events.append((t0 + k * 60_000_000 + 1, 2, data))
        for k in range(3):
            events.append((t0 + k * 150_000_000 + 2, 3, k))
        for t, kind, what in sorted(events, key=lambda e: (e[0], e[1])):
            if kind == 0:
                a, b = what
                w.write_velodyne_scan(packets[a:b], stamps[a:b])
            elif kind == 1:
                cam, i = what
                img = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
                w.write_compressed_image(cam, cv2.imencode(".jpg", img)[1].tobytes(), t)
            elif kind == 2:
                w.write_position_packet(what, t)
            else:
                w.write_diagnostics(t, [DiagnosticStatus("litmap record: lidar", 0, "ok", "velodyne",
                                                         {"packets": str(what)})])
    return path


def small_bag(shared: Path, out: Path, packets: int = 300) -> Path:
    """A ROS 2 sqlite3 bag of the real capture's first packets (scans of 76), two JPEG frames, a
    camera info and a foreign topic."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from recorder.imports.rosbag import _register_velodyne

    raw, stamps, _ = read_capture(shared / VLP16)
    raw, st_ns = raw[:packets], (stamps[:packets] * 1e9).round().astype(np.int64)
    store = get_typestore(Stores.ROS2_HUMBLE)
    _register_velodyne(store, False)
    t = store.types

    def time(ns: int):
        return t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)

    def header(ns: int, frame: str):
        return t["std_msgs/msg/Header"](stamp=time(ns), frame_id=frame)

    path = out / "bag"
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        scan = writer.add_connection("/velodyne_packets", "velodyne_msgs/msg/VelodyneScan", typestore=store)
        jpg = writer.add_connection("/cam1/image_raw/compressed", "sensor_msgs/msg/CompressedImage", typestore=store)
        other = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        for s in range(0, packets, 76):
            p, st = raw[s:s + 76], st_ns[s:s + 76]
            msg = t["velodyne_msgs/msg/VelodyneScan"](
                header=header(int(st[-1]), "velodyne"),
                packets=[t["velodyne_msgs/msg/VelodynePacket"](stamp=time(int(x)), data=row) for row, x in zip(p, st)])
            writer.write(scan, int(st[-1]), store.serialize_cdr(msg, "velodyne_msgs/msg/VelodyneScan"))
            if s % 152 == 0:
                img = cv2.imencode(".jpg", np.full((24, 32, 3), s % 255, np.uint8))[1]
                writer.write(jpg, int(st[0]), store.serialize_cdr(
                    t["sensor_msgs/msg/CompressedImage"](header=header(int(st[0]), "cam1"), format="jpeg", data=img),
                    "sensor_msgs/msg/CompressedImage"))
                writer.write(other, int(st[0]), store.serialize_cdr(t["std_msgs/msg/String"](data="hi"),
                                                                    "std_msgs/msg/String"))
    return path
