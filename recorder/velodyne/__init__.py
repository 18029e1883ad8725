"""The Velodyne packet codec: models, decoding, encoding, scan assembly, position packets, calibration files.

One module family used by the recorder, the simulator, the importers and the replay.
"""

from calib.lidar_models import MODELS, SensorModel, UnknownModelError, get_model, model_from_product_id

from .calibration import CalibrationError, load_calibration
from .decode import (
    LAST,
    SECOND_STRONGEST,
    STRONGEST,
    DecodedPoints,
    beam_geometry,
    decode_packets,
    sensor_time_s,
)
from .encode import encode_points, encode_ranges, pack_dual_returns, synthetic_puck, to_distance_units
from .packet import (
    PACKET_DTYPE,
    PACKET_SIZE,
    POSITION_PACKET_SIZE,
    RETURN_DUAL,
    RETURN_LAST,
    RETURN_MODE_NAMES,
    RETURN_STRONGEST,
    PacketFields,
    PacketProblems,
    build_packets,
    stack_payloads,
    view_packets,
)
from .position import PositionFix, decode_position_packets
from .scans import Scan, ScanAssembler, ScanCutter, assemble_scans

__all__ = [
    "CalibrationError",
    "DecodedPoints",
    "LAST",
    "MODELS",
    "PACKET_DTYPE",
    "PACKET_SIZE",
    "POSITION_PACKET_SIZE",
    "PacketFields",
    "PacketProblems",
    "PositionFix",
    "RETURN_DUAL",
    "RETURN_LAST",
    "RETURN_MODE_NAMES",
    "RETURN_STRONGEST",
    "SECOND_STRONGEST",
    "STRONGEST",
    "Scan",
    "ScanAssembler",
    "ScanCutter",
    "SensorModel",
    "UnknownModelError",
    "assemble_scans",
    "beam_geometry",
    "build_packets",
    "decode_packets",
    "decode_position_packets",
    "encode_points",
    "encode_ranges",
    "get_model",
    "load_calibration",
    "model_from_product_id",
    "pack_dual_returns",
    "sensor_time_s",
    "stack_payloads",
    "synthetic_puck",
    "to_distance_units",
    "view_packets",
]
