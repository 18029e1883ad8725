"""Writing a litmap recording: one MCAP file, flushed after every message so a kill loses one chunk."""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
from mcap_ros2._dynamic import serialize_dynamic

from .schemas import (
    CAMERA_EXPOSURE,
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    DIAGNOSTIC_ARRAY,
    DIAGNOSTICS_TOPIC,
    METADATA_NAME,
    MSGDEFS,
    POSITION_PACKET,
    POSITION_TOPIC,
    RECORDER_VERSION,
    VELODYNE_SCAN,
    VELODYNE_TOPIC,
    RecordingError,
    camera_exposure_topic,
    camera_image_topic,
    camera_info_topic,
    encode_position_packet,
    encode_velodyne_scan,
    ros_header,
)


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
        topic: str = VELODYNE_TOPIC,
    ) -> None:
        """One VelodyneScan; header stamp and default log time = last packet's receive stamp. `topic` is
        INVALID_TOPIC for packets kept apart because they failed validation."""
        stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
        if stamps_ns.size == 0:
            raise RecordingError(f"{self.path}: refusing to write an empty VelodyneScan")
        last = int(stamps_ns[-1])
        data = encode_velodyne_scan(packets, stamps_ns, last, frame_id)
        self.write_raw(topic, VELODYNE_SCAN, data, last if log_time_ns is None else log_time_ns, last)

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
            "header": ros_header(stamp_ns, frame_id or camera),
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

    def write_camera_exposure(self, camera: str, stamp_ns: int, exposure_s: float, gain: float, *,
                              log_time_ns: int | None = None) -> None:
        """The exposure time (s) and analogue gain of the frame captured at `stamp_ns`."""
        msg = {"header": ros_header(stamp_ns, camera), "exposure_s": float(exposure_s), "gain": float(gain)}
        self.write_raw(camera_exposure_topic(camera), CAMERA_EXPOSURE, self._encode(CAMERA_EXPOSURE, msg),
                       stamp_ns if log_time_ns is None else log_time_ns, stamp_ns)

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
            "header": ros_header(stamp_ns, frame_id or camera),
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
            "header": ros_header(stamp_ns, ""),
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
