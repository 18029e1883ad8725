"""MCAP recording layout: the one place that writes and reads litmap recordings.

`schemas` holds the layout (topics, message definitions, metadata keys) and the CDR codec, `writer` the
writer, `reader` the reader that also reads files cut by a crash, `salvage` the rewrite of such a file.
"""

from .output import OutputError
from .reader import (
    CameraExposureMsg,
    CameraInfoMsg,
    ChunkDamage,
    CompressedImageMsg,
    RawMessage,
    RecordingReader,
    RecordingSummary,
    TopicSummary,
)
from .salvage import SalvageResult, recover_recording, salvage_messages
from .schemas import (
    CAMERA_EXPOSURE,
    CAMERA_EXPOSURE_DEF,
    CAMERA_INFO,
    CAMERA_INFO_DEF,
    COMPRESSED_IMAGE,
    COMPRESSED_IMAGE_DEF,
    DIAGNOSTIC_ARRAY,
    DIAGNOSTIC_ARRAY_DEF,
    DIAGNOSTICS_TOPIC,
    IMAGE_TOPIC_SUFFIX,
    INVALID_TOPIC,
    MAGIC,
    META_LIDAR_MODEL,
    META_RECORDER_VERSION,
    META_RIG,
    META_SOURCE,
    METADATA_NAME,
    MSGDEFS,
    POSITION_PACKET,
    POSITION_PACKET_DEF,
    POSITION_TOPIC,
    RECORDER_VERSION,
    VELODYNE_SCAN,
    VELODYNE_SCAN_DEF,
    VELODYNE_TOPIC,
    RecordingError,
    camera_exposure_topic,
    camera_image_topic,
    camera_info_topic,
    camera_of_topic,
    decode_position_packet,
    decode_velodyne_scan,
    encode_position_packet,
    encode_velodyne_scan,
    ros_header,
)
from .writer import DiagnosticStatus, RecordingWriter

__all__ = [
    "CAMERA_EXPOSURE", "CAMERA_EXPOSURE_DEF", "CAMERA_INFO", "CAMERA_INFO_DEF", "CameraExposureMsg",
    "camera_exposure_topic", "COMPRESSED_IMAGE", "COMPRESSED_IMAGE_DEF", "DIAGNOSTICS_TOPIC",
    "DIAGNOSTIC_ARRAY", "DIAGNOSTIC_ARRAY_DEF", "IMAGE_TOPIC_SUFFIX", "INVALID_TOPIC", "MAGIC",
    "POSITION_PACKET_DEF",
    "VELODYNE_SCAN_DEF",
    "META_LIDAR_MODEL", "META_RECORDER_VERSION", "META_RIG", "META_SOURCE", "METADATA_NAME", "MSGDEFS",
    "POSITION_PACKET", "POSITION_TOPIC", "RECORDER_VERSION", "VELODYNE_SCAN", "VELODYNE_TOPIC", "CameraInfoMsg",
    "ChunkDamage", "CompressedImageMsg", "DiagnosticStatus", "RawMessage", "RecordingError", "RecordingReader",
    "RecordingSummary", "RecordingWriter", "SalvageResult", "TopicSummary", "camera_image_topic",
    "camera_info_topic", "camera_of_topic", "decode_position_packet", "decode_velodyne_scan",
    "encode_position_packet", "encode_velodyne_scan", "recover_recording", "OutputError", "ros_header",
    "salvage_messages",
]
