"""The MCAP layout of a litmap recording: topics, message definitions, metadata keys and the CDR codec.

Recordings use ROS 2 message definitions (CDR, ``ros2msg`` schemas) so Foxglove, Rerun and ``ros2 bag``
open them without litmap. ``/velodyne_packets`` is encoded and decoded here with numpy because it carries
750-3000 packets/s; the low-rate types go through mcap_ros2's serializer (see the writer).
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

from recorder.velodyne.packet import PACKET_SIZE

RECORDER_VERSION = "0.1.0"
MAGIC = b"\x89MCAP0\r\n"

VELODYNE_TOPIC = "/velodyne_packets"
INVALID_TOPIC = "/velodyne_packets_invalid"  # right-sized packets that fail packet.check_packets, kept apart
POSITION_TOPIC = "/velodyne_position"
DIAGNOSTICS_TOPIC = "/diagnostics"
METADATA_NAME = "litmap"  # the metadata record every recording carries
# keys of that record
META_RIG = "rig"  # the rig file's text
META_RECORDER_VERSION = "recorder_version"
META_LIDAR_MODEL = "lidar_model"
META_SOURCE = "source"  # what made the file: litmap record, litmap sim, an import
IMAGE_TOPIC_SUFFIX = "/image_raw/compressed"
CAMERA_INFO_TOPIC_SUFFIX = "/camera_info"
EXPOSURE_TOPIC_SUFFIX = "/exposure"  # per frame, when the camera reports its exposure time and gain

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
CAMERA_EXPOSURE = "litmap_msgs/msg/CameraExposure"
CAMERA_EXPOSURE_DEF = _msgdef(
    "# header.stamp = the frame's capture stamp (its CompressedImage's header stamp)\n"
    "std_msgs/Header header\nfloat64 exposure_s\nfloat64 gain\n",
    _HEADER,
    _TIME,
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
    CAMERA_EXPOSURE: CAMERA_EXPOSURE_DEF,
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
    return f"/{camera}{IMAGE_TOPIC_SUFFIX}"


def camera_info_topic(camera: str) -> str:
    return f"/{camera}{CAMERA_INFO_TOPIC_SUFFIX}"


def camera_exposure_topic(camera: str) -> str:
    return f"/{camera}{EXPOSURE_TOPIC_SUFFIX}"


def camera_of_topic(topic: str, suffix: str = IMAGE_TOPIC_SUFFIX) -> str | None:
    """The camera name of `/<camera><suffix>`, or None when the topic is not one."""
    if topic.startswith("/") and topic.endswith(suffix) and len(topic) > len(suffix) + 1:
        return topic[1 : -len(suffix)]
    return None


def split_ns(ns: int) -> tuple[int, int]:
    return ns // 1_000_000_000, ns % 1_000_000_000


# --------------------------------------------------------------------------------------------- CDR codec


def ros_header(stamp_ns: int, frame_id: str) -> dict[str, Any]:
    sec, nsec = split_ns(stamp_ns)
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
    head = bytearray(struct.pack("<iII", *split_ns(header_stamp_ns), len(fid)) + fid)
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
    return _CDR_LE + struct.pack("<iII", *split_ns(stamp_ns), len(data)) + bytes(data)


def decode_position_packet(data: bytes | memoryview) -> tuple[bytes, int]:
    sec, nsec, n = struct.unpack_from("<iII", data, 4)
    return bytes(data[16 : 16 + n]), sec * 1_000_000_000 + nsec
