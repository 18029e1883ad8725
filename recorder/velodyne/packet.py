"""The 1206-byte Velodyne data packet as a numpy structured dtype, and checks on raw payloads.

Everything here works on many packets at once: a recording is parsed by viewing its bytes through
`PACKET_DTYPE`, never by looping over packets or points.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from calib.lidar_models import BLOCKS_PER_PACKET, CHANNELS_PER_BLOCK, MODEL_BY_PRODUCT_ID

PACKET_SIZE = 1206
POSITION_PACKET_SIZE = 512
BLOCK_FLAG = 0xEEFF  # bytes FF EE on the wire: upper bank, the only bank of 16/32-laser sensors
AZIMUTH_UNITS = 36000  # hundredths of a degree per turn

RETURN_STRONGEST = 0x37
RETURN_LAST = 0x38
RETURN_DUAL = 0x39
RETURN_MODE_NAMES = {RETURN_STRONGEST: "strongest", RETURN_LAST: "last", RETURN_DUAL: "dual"}
# header bytes a sensor litmap decodes can send: early firmware leaves the return mode 0x00 (strongest)
VALID_RETURN_MODES = (0x00, RETURN_STRONGEST, RETURN_LAST, RETURN_DUAL)
VALID_PRODUCT_IDS = tuple(sorted(MODEL_BY_PRODUCT_ID))

CHANNEL_DTYPE = np.dtype([("distance", "<u2"), ("reflectivity", "u1")])
BLOCK_DTYPE = np.dtype(
    [("flag", "<u2"), ("azimuth", "<u2"), ("channels", CHANNEL_DTYPE, (CHANNELS_PER_BLOCK,))]
)
PACKET_DTYPE = np.dtype(
    [
        ("blocks", BLOCK_DTYPE, (BLOCKS_PER_PACKET,)),
        ("timestamp", "<u4"),  # microseconds past the top of the hour
        ("return_mode", "u1"),
        ("product_id", "u1"),
    ]
)
assert PACKET_DTYPE.itemsize == PACKET_SIZE


@dataclass
class PacketProblems:
    """What was wrong with the packets a decode skipped, and where (indices into the input)."""

    short_or_long: list[int] = field(default_factory=list)
    bad_flag: list[int] = field(default_factory=list)
    bad_azimuth: list[int] = field(default_factory=list)
    bad_header: list[int] = field(default_factory=list)  # a return-mode or product byte no sensor sends

    @property
    def count(self) -> int:
        return len(self.short_or_long) + len(self.bad_flag) + len(self.bad_azimuth) + len(self.bad_header)

    def extend(self, other: PacketProblems, offset: int = 0) -> None:
        for name in ("short_or_long", "bad_flag", "bad_azimuth", "bad_header"):
            getattr(self, name).extend(i + offset for i in getattr(other, name))

    def message(self, where: str = "input") -> str:
        """One line for the user: how many packets were skipped, why, and the first few positions."""
        if not self.count:
            return ""
        parts = []
        for label, idx in (
            ("wrong size", self.short_or_long),
            ("bad block flag", self.bad_flag),
            ("impossible azimuth", self.bad_azimuth),
            ("unknown return-mode or product byte", self.bad_header),
        ):
            if idx:
                first = ", ".join(str(i) for i in idx[:5]) + (", ..." if len(idx) > 5 else "")
                parts.append(f"{len(idx)} {label} (packet {first})")
        return f"{where}: skipped {self.count} corrupt Velodyne packet(s): " + "; ".join(parts)


def stack_payloads(payloads: Sequence[bytes] | np.ndarray) -> tuple[np.ndarray, np.ndarray, PacketProblems]:
    """Payloads of any length → (N, 1206) uint8 of the well-sized ones, their input indices, problems."""
    problems = PacketProblems()
    if isinstance(payloads, np.ndarray):
        if payloads.ndim != 2 or payloads.shape[1] != PACKET_SIZE:
            raise ValueError(f"packet array must be (N, {PACKET_SIZE}) uint8, got {payloads.shape}")
        return np.ascontiguousarray(payloads, dtype=np.uint8), np.arange(len(payloads)), problems
    sizes = np.fromiter((len(p) for p in payloads), dtype=np.int64, count=len(payloads))
    keep = np.flatnonzero(sizes == PACKET_SIZE)
    problems.short_or_long.extend(np.flatnonzero(sizes != PACKET_SIZE).tolist())
    buf = b"".join(payloads[i] for i in keep) if len(keep) != len(payloads) else b"".join(payloads)
    return np.frombuffer(buf, dtype=np.uint8).reshape(-1, PACKET_SIZE), keep, problems


def view_packets(raw: np.ndarray) -> np.ndarray:
    """(N, 1206) uint8 → (N,) PACKET_DTYPE view, no copy."""
    raw = np.ascontiguousarray(raw, dtype=np.uint8)
    return raw.reshape(-1).view(PACKET_DTYPE)


class PacketFields:
    """Cheap strided views of a (N, 1206) uint8 packet array's fields.

    Reading nested structured-dtype fields goes through a slow generic path; the same fields as
    16-bit words of the raw bytes are plain strided views (blocks are 100 bytes, so word 50·b is
    block b's flag and word 50·b + 1 its azimuth).
    """

    def __init__(self, raw: np.ndarray):
        self.raw = np.ascontiguousarray(raw, dtype=np.uint8).reshape(-1, PACKET_SIZE)
        words = self.raw.view("<u2")
        self.flags = words[:, 0:600:50]
        self.azimuth = words[:, 1:600:50]
        self.return_mode = self.raw[:, 1204]
        self.product_id = self.raw[:, 1205]

    def __len__(self) -> int:
        return len(self.raw)

    @property
    def timestamp(self) -> np.ndarray:
        """µs past the hour, (N,) uint32."""
        return self.raw[:, 1200:1204].copy().view("<u4")[:, 0]


_RETURN_MODE_OK = np.isin(np.arange(256), VALID_RETURN_MODES)
_PRODUCT_OK = np.isin(np.arange(256), VALID_PRODUCT_IDS)


def check_packets(fields: PacketFields) -> tuple[np.ndarray, PacketProblems]:
    """Mask of valid packets: every block flag 0xEEFF, every azimuth ≤ 360°, and a return-mode and
    product byte a supported sensor sends. Each invalid packet is reported under its first failure.

    Real sensors do report exactly 36000 (= 0°) now and then; anything above is corruption. Garbage of
    the right size passes all three by chance with odds below 2⁻¹⁹², so only valid packets count.
    The numba kernel (`kernels._status`) applies the same rule in the same order.
    """
    problems = PacketProblems()
    flag_ok = (fields.flags == BLOCK_FLAG).all(axis=1)
    azimuth_ok = (fields.azimuth <= AZIMUTH_UNITS).all(axis=1)
    header_ok = _RETURN_MODE_OK[fields.return_mode] & _PRODUCT_OK[fields.product_id]
    problems.bad_flag.extend(np.flatnonzero(~flag_ok).tolist())
    problems.bad_azimuth.extend(np.flatnonzero(flag_ok & ~azimuth_ok).tolist())
    problems.bad_header.extend(np.flatnonzero(flag_ok & azimuth_ok & ~header_ok).tolist())
    return flag_ok & azimuth_ok & header_ok, problems


def valid_packets(raw: np.ndarray) -> np.ndarray:
    """Boolean mask of the valid packets of a (N, 1206) uint8 array (`check_packets`' rule)."""
    return check_packets(PacketFields(raw))[0]


def last_block_azimuth(fields: PacketFields) -> np.ndarray:
    """Azimuth of the last block of each packet, the one scan cutting is decided on."""
    return fields.azimuth[:, BLOCKS_PER_PACKET - 1].astype(np.int64)


def build_packets(
    azimuth: np.ndarray,
    distance: np.ndarray,
    reflectivity: np.ndarray,
    timestamp_us: np.ndarray,
    return_mode: int | np.ndarray,
    product_id: int | np.ndarray,
) -> np.ndarray:
    """Raw fields → (N, 1206) uint8 packets, exactly as a sensor lays them out.

    azimuth (N, 12) in 0.01°, distance (N, 12, 32) in the model's distance units, reflectivity
    (N, 12, 32), timestamp (N,) µs past the hour.
    """
    azimuth = np.asarray(azimuth)
    n = azimuth.shape[0]
    packets = np.zeros(n, dtype=PACKET_DTYPE)
    packets["blocks"]["flag"] = BLOCK_FLAG
    packets["blocks"]["azimuth"] = azimuth
    packets["blocks"]["channels"]["distance"] = distance
    packets["blocks"]["channels"]["reflectivity"] = reflectivity
    packets["timestamp"] = timestamp_us
    packets["return_mode"] = return_mode
    packets["product_id"] = product_id
    return packets.view(np.uint8).reshape(n, PACKET_SIZE)
