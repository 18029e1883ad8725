"""Import ROS 1 ``.bag`` files and ROS 2 bag folders (sqlite3 or mcap storage) into a litmap recording.

VelodyneScan payloads are unpacked with numpy (the per-packet object path of a generic deserializer is
slow at thousands of packets per second); images and camera infos go through rosbags' typestore.
"""

from __future__ import annotations

import os
import re
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import apsw
import cv2
import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag1 import ReaderError as Rosbag1ReaderError
from rosbags.rosbag2 import ReaderError as Rosbag2ReaderError
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from ..recording import (
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    IMAGE_TOPIC_SUFFIX,
    META_LIDAR_MODEL,
    META_SOURCE,
    METADATA_NAME,
    VELODYNE_SCAN,
    RecordingWriter,
    decode_velodyne_scan,
)
from ..recording.schemas import CAMERA_INFO_TOPIC_SUFFIX
from ..velodyne.packet import PACKET_SIZE
from . import ImportFormatError, ImportReport, NothingImportedError, detect_format

try:  # the zstd rosbags decompresses bag files with (Python 3.14's own, or the backport)
    from compression.zstd import ZstdError
except ImportError:  # pragma: no cover - Python < 3.14
    from backports.zstd import ZstdError

PACKET = "velodyne_msgs/msg/VelodynePacket"
IMAGE = "sensor_msgs/msg/Image"
JPEG_QUALITY = 95

_VELODYNE_ROS1 = {
    VELODYNE_SCAN: "std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets\n",
    PACKET: "time stamp\nuint8[1206] data\n",
}
_VELODYNE_ROS2 = {
    VELODYNE_SCAN: "std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets\n",
    PACKET: "builtin_interfaces/Time stamp\nuint8[1206] data\n",
}
_SUFFIXES = (  # how other tools name image topics, most specific first
    IMAGE_TOPIC_SUFFIX,
    "/image_rect_color/compressed",
    "/image_color/compressed",
    "/image_rect/compressed",
    "/image/compressed",
    "/compressed",
    "/image_raw",
    "/image_rect_color",
    "/image_color",
    "/image_rect",
    "/image",
    CAMERA_INFO_TOPIC_SUFFIX,
)


class BagError(ImportFormatError):
    """The bag cannot be opened or read."""


# what the bag libraries raise on a damaged bag: its storage (sqlite pages, zstd frames, mcap records) or
# its index; caught around opening and reading so what was read before the damage is kept
BAG_READ_ERRORS = (AnyReaderError, Rosbag1ReaderError, Rosbag2ReaderError, apsw.Error, ZstdError, OSError,
                   ValueError, KeyError, IndexError, struct.error, EOFError)
# what decoding one message of the wrong (or an unknown) type raises; that message is skipped and counted
MESSAGE_ERRORS = (SerdeError, ValueError, KeyError, IndexError, TypeError, AttributeError, struct.error)
WANTED = (VELODYNE_SCAN, "sensor_msgs/msg/Image", COMPRESSED_IMAGE, CAMERA_INFO)


def _first_line(err: BaseException) -> str:
    return str(err).splitlines()[0] if str(err).strip() else type(err).__name__


def camera_name(topic: str) -> str:
    """Camera name from an image/camera_info topic: ``/front/image_raw`` -> ``front``."""
    t = topic.rstrip("/")
    for suffix in _SUFFIXES:
        if t.endswith(suffix):
            t = t[: -len(suffix)]
            break
    name = re.sub(r"[^A-Za-z0-9_]+", "_", t.strip("/").replace("/", "_")).strip("_")
    return name or "camera"


def _register_velodyne(store: Typestore, ros1: bool) -> None:
    defs = _VELODYNE_ROS1 if ros1 else _VELODYNE_ROS2
    missing = {}
    for name, text in defs.items():
        if name not in store.fielddefs:
            missing.update(get_types_from_msg(text, name))
    if missing:
        store.register(missing)


def _scan_ros1(raw: bytes | memoryview) -> tuple[np.ndarray, np.ndarray]:
    """ROS 1 VelodyneScan wire format: header (seq, time, string), uint32 count, packets of 8 + 1206 bytes."""
    buf = memoryview(raw)
    (flen,) = struct.unpack_from("<I", buf, 12)
    p = 16 + flen
    (n,) = struct.unpack_from("<I", buf, p)
    p += 4
    stride = 8 + PACKET_SIZE
    if len(buf) != p + n * stride:
        raise ValueError(f"ROS 1 VelodyneScan of {len(buf)} bytes does not hold {n} packets")
    arr = np.frombuffer(buf, np.uint8, count=n * stride, offset=p).reshape(n, stride)
    times = arr[:, :8].copy().view("<u4").astype(np.int64)
    return np.ascontiguousarray(arr[:, 8:]), times[:, 0] * 1_000_000_000 + times[:, 1]


def _scan_generic(msg: Any) -> tuple[np.ndarray, np.ndarray]:
    pk = np.array([np.asarray(p.data, np.uint8) for p in msg.packets], np.uint8).reshape(-1, PACKET_SIZE)
    st = np.array([p.stamp.sec * 1_000_000_000 + p.stamp.nanosec for p in msg.packets], np.int64)
    return pk, st


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def image_to_bgr(msg: Any) -> np.ndarray:
    """sensor_msgs/Image pixels as an 8-bit BGR or grey array; mono16 keeps its high byte."""
    enc, h, w, step = msg.encoding.lower(), int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, np.uint8)
    channels = {
        "rgb8": 3,
        "bgr8": 3,
        "mono8": 1,
        "8uc1": 1,
        "8uc3": 3,
        "bgra8": 4,
        "rgba8": 4,
        "mono16": 2,
        "16uc1": 2,
    }
    if enc not in channels:
        raise ValueError(f"unsupported image encoding {msg.encoding!r}")
    rows = data[: h * step].reshape(h, step)[:, : w * channels[enc]]
    if enc in ("mono16", "16uc1"):
        px = rows.copy().view(">u2" if msg.is_bigendian else "<u2").reshape(h, w)
        return (px >> 8).astype(np.uint8)
    img = rows.reshape(h, w, channels[enc]) if channels[enc] > 1 else rows.reshape(h, w)
    conv = {"rgb8": cv2.COLOR_RGB2BGR, "bgra8": cv2.COLOR_BGRA2BGR, "rgba8": cv2.COLOR_RGBA2BGR}.get(enc)
    return cv2.cvtColor(img, conv) if conv is not None else np.ascontiguousarray(img)


def _bag_paths(path: Path) -> tuple[list[Path], bool]:
    fmt = detect_format(path)
    if fmt == "rosbag1":
        return [path], True
    if fmt != "rosbag2":
        raise BagError(f"{path}: not a ROS bag (looks like {fmt})")
    folder = path if path.is_dir() else path.parent
    if not (folder / "metadata.yaml").exists():
        raise BagError(f"{path}: ROS 2 bag folder {folder} has no metadata.yaml")
    return [folder], False


def import_bag(
    path: str | os.PathLike[str],
    out_mcap: str | os.PathLike[str],
    *,
    model: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    chunk_size: int = 1 << 20,
) -> ImportReport:
    """Convert the Velodyne scans, images and camera infos of a ROS 1/2 bag; other topics are counted."""
    path = Path(path)
    paths, ros1 = _bag_paths(path)
    report = ImportReport(str(path), str(out_mcap))
    default = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    _register_velodyne(default, ros1)
    try:
        reader = AnyReader(paths, default_typestore=default)
        reader.open()
    except BAG_READ_ERRORS as err:
        raise BagError(f"{path}: cannot open bag: {_first_line(err)}") from None
    meta = {META_SOURCE: path.name, "importer": "litmap.recorder.imports.rosbag"}
    if model:
        meta[META_LIDAR_MODEL] = model
    try:
        _register_velodyne(reader.typestore, ros1)
        wanted = {VELODYNE_SCAN, COMPRESSED_IMAGE, IMAGE, CAMERA_INFO}
        conns = [c for c in reader.connections if c.msgtype in wanted]
        for c in reader.connections:
            if c.msgtype not in wanted:
                report.ignore(f"topic {c.topic} ({c.msgtype})", c.msgcount)
        compressed_cams = {camera_name(c.topic) for c in conns if c.msgtype == COMPRESSED_IMAGE}
        for c in conns:
            if c.msgtype == IMAGE and camera_name(c.topic) in compressed_cams:
                report.problems.append(
                    f"{path}: raw image topic {c.topic} skipped; camera "
                    f"{camera_name(c.topic)!r} already has a compressed topic"
                )
        conns = [c for c in conns if not (c.msgtype == IMAGE and camera_name(c.topic) in compressed_cams)]
        total = sum(c.msgcount for c in conns)
        with RecordingWriter(out_mcap, metadata=meta, chunk_size=chunk_size) as writer:
            try:
                _convert(reader, conns, writer, report, ros1, progress, total)
            except BAG_READ_ERRORS as err:
                report.truncated = report.damaged = True
                report.problems.append(
                    f"{path}: bag unreadable after {report.scans + report.images + report.camera_infos} "
                    f"messages ({_first_line(err)}); kept every message read before the damage")
            writer.add_metadata(METADATA_NAME + "_import", report.as_metadata())
    finally:
        try:
            reader.close()
        except BAG_READ_ERRORS:  # closing a damaged bag can fail too; what was read is written already
            pass
    if report.scans + report.images + report.camera_infos == 0:
        Path(out_mcap).unlink(missing_ok=True)
        raise NothingImportedError(f"{path}: nothing to import: found {_found(report)}")
    return report


def _found(report: ImportReport) -> str:
    """What a bag held instead of importable messages (topics and types, undecodable messages, damage)."""
    parts = [f"{k} ({n} messages)" if k.startswith("topic ") else f"{n} {k}" for k, n in report.ignored.items()]
    parts += [p.split(": ", 1)[-1] for p in report.problems]
    wanted = ", ".join(WANTED)
    return ("; ".join(parts) or "no messages") + f"; litmap imports {wanted}"


def _convert(
    reader: AnyReader,
    conns: list[Any],
    writer: RecordingWriter,
    report: ImportReport,
    ros1: bool,
    progress: Callable[[int, int], None] | None,
    total: int,
) -> None:
    undecodable: dict[str, int] = {}
    read: dict[tuple[str, str], int] = {}
    try:
        for done, (conn, t_ns, raw) in enumerate(reader.messages(connections=conns), 1):
            if progress is not None and done % 256 == 0:
                progress(done, total)
            read[conn.topic, conn.msgtype] = read.get((conn.topic, conn.msgtype), 0) + 1
            try:
                _convert_one(reader, conn, t_ns, raw, writer, report, ros1)
            except MESSAGE_ERRORS as err:
                key = f"{conn.topic} ({conn.msgtype})"
                if key not in undecodable:
                    report.problems.append(f"{reader.paths[0]}: {conn.topic}: a message is not a valid "
                                           f"{conn.msgtype} ({_first_line(err)}); such messages skipped")
                undecodable[key] = undecodable.get(key, 0) + 1
    finally:
        for key, n in undecodable.items():
            report.ignore(f"undecodable {key}", n)
    for conn in conns:  # the index promised messages that the storage did not give (another type, damage)
        got = read.get((conn.topic, conn.msgtype), 0)
        if got < conn.msgcount and not report.truncated:
            report.problems.append(
                f"{reader.paths[0]}: {conn.topic}: the bag lists {conn.msgcount} {conn.msgtype} message(s) but "
                f"{got} could be read (its metadata and storage disagree on the type, or the bag is damaged)")
            report.ignore(f"missing {conn.topic} ({conn.msgtype})", conn.msgcount - got)
    if progress is not None:
        progress(total, total)


def _convert_one(reader: AnyReader, conn: Any, t_ns: int, raw: bytes, writer: RecordingWriter,
                 report: ImportReport, ros1: bool) -> None:
    """Write one bag message; raises one of MESSAGE_ERRORS when it is not what its type says."""
    if conn.msgtype == VELODYNE_SCAN:
        try:
            packets, stamps = _scan_ros1(raw) if ros1 else decode_velodyne_scan(raw)[:2]
        except (ValueError, struct.error):
            packets, stamps = _scan_generic(reader.deserialize(raw, conn.msgtype))
        if len(stamps) == 0:
            report.ignore("empty_velodyne_scan")
            return
        writer.write_velodyne_scan(packets, stamps, log_time_ns=t_ns)
        report.scans += 1
        report.data_packets += len(stamps)
        return
    msg: Any = reader.deserialize(raw, conn.msgtype)
    cam = camera_name(conn.topic)
    if conn.msgtype == COMPRESSED_IMAGE:
        writer.write_compressed_image(
            cam,
            np.asarray(msg.data, np.uint8).tobytes(),
            _stamp_ns(msg.header),
            log_time_ns=t_ns,
            format=msg.format or "jpeg",
            frame_id=msg.header.frame_id or None,
        )
        report.images += 1
    elif conn.msgtype == IMAGE:
        try:
            img = image_to_bgr(msg)
        except ValueError as err:
            key = f"image_encoding_{msg.encoding}"
            if key not in report.ignored:
                report.problems.append(f"{reader.paths[0]}: {conn.topic}: {err}; those images skipped")
            report.ignore(key)
            return
        ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            report.ignore("jpeg_encode_failed")
            return
        writer.write_compressed_image(
            cam,
            jpg.tobytes(),
            _stamp_ns(msg.header),
            log_time_ns=t_ns,
            format="jpeg",
            frame_id=msg.header.frame_id or None,
        )
        report.images += 1
    else:
        k = getattr(msg, "k", None)
        k = msg.K if k is None else k
        d = getattr(msg, "d", None)
        d = msg.D if d is None else d
        r = getattr(msg, "r", None)
        r = msg.R if r is None else r
        p = getattr(msg, "p", None)
        p = msg.P if p is None else p
        writer.write_camera_info(
            cam,
            msg.width,
            msg.height,
            k,
            np.asarray(d, float).tolist(),
            msg.distortion_model,
            _stamp_ns(msg.header),
            frame_id=msg.header.frame_id or None,
            R=r,
            P=p,
            log_time_ns=t_ns,
        )
        report.camera_infos += 1
