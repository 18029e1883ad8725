"""Position packets (512 bytes, UDP 8308): the sensor clock, PPS state and the GPS receiver's NMEA line."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .packet import POSITION_PACKET_SIZE

TIMESTAMP_OFFSET = 198
PPS_OFFSET = 202
NMEA_OFFSET = 206
NMEA_LENGTH = 128
PPS_STATES = {0: "absent", 1: "synchronizing", 2: "locked", 3: "error"}


@dataclass
class PositionFix:
    """What one position packet says; latitude/longitude are None without a valid $GPRMC fix."""

    timestamp_us: int
    pps: str
    nmea: str
    valid: bool
    latitude: float | None
    longitude: float | None
    utc: str | None


def _degrees(value: str, hemisphere: str) -> float | None:
    if not value:
        return None
    head, minutes = value.split(".")[0][:-2], float(value[len(value.split(".")[0]) - 2:])
    deg = float(head or 0) + minutes / 60.0
    return -deg if hemisphere in ("S", "W") else deg


def parse_nmea(sentence: str) -> tuple[bool, float | None, float | None, str | None]:
    """(valid, lat, lon, hhmmss) from an RMC sentence; anything else gives (False, None, None, None)."""
    body = sentence.strip().split("*")[0]
    fields = body.split(",")
    if len(fields) < 10 or not fields[0].endswith("RMC"):
        return False, None, None, None
    try:
        lat = _degrees(fields[3], fields[4])
        lon = _degrees(fields[5], fields[6])
    except ValueError:
        return False, None, None, fields[1] or None
    return fields[2] == "A", lat, lon, fields[1] or None


def decode_position_packets(raw: np.ndarray) -> list[PositionFix]:
    """(N, 512) uint8 position packets → one PositionFix each."""
    raw = np.asarray(raw, dtype=np.uint8).reshape(-1, POSITION_PACKET_SIZE)
    stamps = raw[:, TIMESTAMP_OFFSET:TIMESTAMP_OFFSET + 4].copy().view("<u4")[:, 0]
    pps = raw[:, PPS_OFFSET]
    fixes = []
    for i in range(len(raw)):
        text = raw[i, NMEA_OFFSET:NMEA_OFFSET + NMEA_LENGTH].tobytes().split(b"\x00")[0]
        nmea = text.decode("ascii", errors="replace").strip()
        valid, lat, lon, utc = parse_nmea(nmea)
        fixes.append(PositionFix(int(stamps[i]), PPS_STATES.get(int(pps[i]), "unknown"), nmea, valid, lat, lon, utc))
    return fixes
