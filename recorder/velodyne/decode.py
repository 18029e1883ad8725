"""Data packets → points: a numba kernel (kernels.py, the default) and its numpy reference (here),
vectorised over many packets, which it must match byte for byte.

Conventions (those of the ROS velodyne driver, which velodyne-decoder and most tools share):
- frame: x forward, y left, z up, metres; the sensor's azimuth grows clockwise seen from above;
- each channel's azimuth is the block azimuth advanced by the packet's mean rotation rate times the
  channel's firing delay, rounded to the sensor's native 0.01°;
- per-laser vertical angle, rotational correction and vertical/horizontal offsets come from the model
  (or a calibration file loaded into it); a laser's vertical offset raises its beam's origin, as the
  VLP-16 and Puck Hi-Res manuals' xyz formula has it;
- dual return: of each block pair, the even block holds the last return and the odd block the strongest,
  or the second strongest when the strongest is also the last; a pair with identical data is one return
  and gives one point.
"""

from __future__ import annotations

import importlib.util
import math
import warnings
from dataclasses import dataclass
from types import ModuleType

import numpy as np

from calib.lidar_models import SensorModel

from .packet import (
    AZIMUTH_UNITS,
    PACKET_SIZE,
    RETURN_DUAL,
    RETURN_LAST,
    PacketFields,
    PacketProblems,
    check_packets,
)

# return_type bits of a decoded point
STRONGEST = 1
LAST = 2
SECOND_STRONGEST = 4

DEFAULT_MIN_RANGE = 0.1
DEFAULT_MAX_RANGE = 200.0

# Two implementations of one decoder: "numba" (kernels.py, the default when numba can be imported) and
# "numpy" (this module, the reference the numba path must match byte for byte). Set DEFAULT_BACKEND or
# pass backend= to choose.
BACKENDS = ("numba", "numpy")
DEFAULT_BACKEND = "numba" if importlib.util.find_spec("numba") is not None else "numpy"
TIME_SOURCES = ("host", "sensor")


@dataclass
class DecodedPoints:
    """Points of a batch of packets, one row per return, in packet order."""

    xyz: np.ndarray  # (M, 3) float32, metres
    intensity: np.ndarray  # (M,) uint8 calibrated reflectivity
    ring: np.ndarray  # (M,) uint16, 0 = lowest beam
    laser: np.ndarray  # (M,) uint8 laser id as in the packet
    azimuth: np.ndarray  # (M,) uint16, 0.01°, after rotation-rate interpolation
    distance: np.ndarray  # (M,) float32 metres along the beam
    time: np.ndarray  # (M,) float64 seconds, absolute
    return_type: np.ndarray  # (M,) uint8 bits: 1 strongest, 2 last, 4 second strongest
    packet: np.ndarray  # (M,) int64 index of the packet in the input
    channel: np.ndarray  # (M,) int16 block * 32 + channel inside the packet

    def __len__(self) -> int:
        return len(self.time)

    def select(self, index: np.ndarray | slice) -> DecodedPoints:
        return DecodedPoints(**{k: v[index] for k, v in self.__dict__.items()})

    @classmethod
    def concatenate(cls, parts: list[DecodedPoints]) -> DecodedPoints:
        if not parts:
            return empty_points()
        return cls(**{k: np.concatenate([getattr(p, k) for p in parts]) for k in cls.__dataclass_fields__})


def empty_points() -> DecodedPoints:
    return DecodedPoints(
        xyz=np.zeros((0, 3), np.float32), intensity=np.zeros(0, np.uint8), ring=np.zeros(0, np.uint16),
        laser=np.zeros(0, np.uint8), azimuth=np.zeros(0, np.uint16), distance=np.zeros(0, np.float32),
        time=np.zeros(0, np.float64), return_type=np.zeros(0, np.uint8), packet=np.zeros(0, np.int64),
        channel=np.zeros(0, np.int16),
    )


def sensor_time_s(timestamp_us: np.ndarray, host_stamps_s: np.ndarray | None) -> np.ndarray:
    """The packets' own clock (µs past the hour) as absolute seconds, the hour taken from the host."""
    past_hour = np.asarray(timestamp_us, dtype=np.float64) * 1e-6
    if host_stamps_s is None:
        return past_hour
    host = np.asarray(host_stamps_s, dtype=np.float64)
    hour = np.floor((host - past_hour + 1800.0) / 3600.0) * 3600.0
    return hour + past_hour


def _packet_rotation_rate(azimuth: np.ndarray, durations: tuple[np.float32, np.float32], dual: np.ndarray):
    """Mean rotation rate of each packet in 0.01°/s, from its first and last block (float32 as the driver)."""
    diff = azimuth[:, -1].astype(np.int32) - azimuth[:, 0]
    diff[diff < 0] += AZIMUTH_UNITS
    duration = np.where(dual, durations[1], durations[0]) if dual.any() else durations[0]
    return diff.astype(np.float32) / duration


def _return_types(
    mode: np.ndarray, distance: np.ndarray, reflectivity: np.ndarray, dual: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(N, 12, 32) return-type bits and a mask of dual-return duplicates to drop."""
    n = len(mode)
    single_type = np.where(mode == RETURN_LAST, LAST, STRONGEST).astype(np.uint8)
    types = np.broadcast_to(single_type[:, None, None], (n, 12, 32)).copy()
    duplicate = np.zeros(types.shape, dtype=bool)
    if dual.any():
        d = distance.reshape(n, 12, 32)[dual]
        r = reflectivity.reshape(n, 12, 32)[dual]
        same = (d[:, 0::2] == d[:, 1::2]) & (r[:, 0::2] == r[:, 1::2])
        last_is_strongest = same | (r[:, 0::2] >= r[:, 1::2])
        pair_types = np.empty((int(dual.sum()), 12, 32), dtype=np.uint8)
        pair_types[:, 0::2] = np.where(last_is_strongest, LAST | STRONGEST, LAST)
        pair_types[:, 1::2] = np.where(last_is_strongest, SECOND_STRONGEST, STRONGEST)
        types[dual] = pair_types
        dup = np.zeros(pair_types.shape, dtype=bool)
        dup[:, 1::2] = same
        duplicate[dual] = dup
    return types, duplicate


def decode_packets(
    raw: np.ndarray,
    model: SensorModel,
    stamps_s: np.ndarray | None = None,
    *,
    time_source: str = "host",
    min_range: float = DEFAULT_MIN_RANGE,
    max_range: float = DEFAULT_MAX_RANGE,
    backend: str | None = None,
) -> tuple[DecodedPoints, PacketProblems]:
    """Decode (N, 1206) uint8 packets with `model`; corrupt packets are skipped and reported.

    stamps_s are host receive times (s). Point time = packet time + firing delay, where packet time is
    the host stamp (`time_source="host"`, what the ROS driver does) or the sensor's own clock
    (`"sensor"`, µs past the hour placed in the host's hour). `backend` is "numba" or "numpy"
    (default: DEFAULT_BACKEND); both give identical arrays.
    """
    raw = np.asarray(raw)
    if raw.ndim != 2 or raw.shape[1] != PACKET_SIZE:
        raise ValueError(f"packets must be (N, {PACKET_SIZE}) uint8, got shape {raw.shape}")
    check_time_source(time_source)
    if stamps_s is not None and len(stamps_s) != len(raw):
        raise ValueError(f"{len(stamps_s)} stamps for {len(raw)} packets")
    if resolve_backend(backend) == "numba":
        decoder = KernelDecoder(model, time_source, min_range, max_range)
        return decoder.points(raw, stamps_s)
    return _decode_numpy(raw, model, stamps_s, time_source, min_range, max_range)


def check_time_source(time_source: str) -> None:
    if time_source not in TIME_SOURCES:
        raise ValueError(f"time_source must be 'host' or 'sensor', not {time_source!r}")


def resolve_backend(backend: str | None) -> str:
    """The backend to run: `backend`, else DEFAULT_BACKEND. A default numba that cannot be imported
    (say, a numba too old for the installed numpy) falls back to numpy with one warning."""
    global DEFAULT_BACKEND
    name = DEFAULT_BACKEND if backend is None else backend
    if name not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, not {name!r}")
    if name == "numba" and numba_error() is not None:
        if backend is not None:
            raise ValueError(f"backend 'numba' is unavailable ({numba_error()}); use backend='numpy'")
        warnings.warn(f"numba is unavailable ({numba_error()}); decoding with numpy", RuntimeWarning, stacklevel=2)
        DEFAULT_BACKEND = name = "numpy"
    return name


def range_window(model: SensorModel, min_range: float, max_range: float) -> tuple[int, int]:
    """Kept raw distances lo..hi (packet units); a raw 0 (no return) is never kept."""
    lo = max(1, math.ceil(min_range / model.distance_resolution_m - 1e-6))
    hi = math.floor(max_range / model.distance_resolution_m + 1e-6)
    return lo, hi


def _decode_numpy(
    raw: np.ndarray, model: SensorModel, stamps_s: np.ndarray | None, time_source: str,
    min_range: float, max_range: float,
) -> tuple[DecodedPoints, PacketProblems]:
    """The numpy reference: large batches go in cache-sized chunks (numpy's many short operations hold
    the GIL, and measured here two decode threads were slower than one)."""
    fields = PacketFields(raw)
    ok, problems = check_packets(fields)
    index = np.flatnonzero(ok)
    packets = fields.raw if len(index) == len(fields) else fields.raw[index]
    if len(packets) == 0:
        return empty_points(), problems

    if stamps_s is not None:
        stamps_s = np.asarray(stamps_s, dtype=np.float64)[index]
    if time_source == "sensor" or stamps_s is None:
        packet_time = sensor_time_s(PacketFields(packets).timestamp, stamps_s)
    else:
        packet_time = stamps_s

    tables = _tables(model)
    lo, hi = range_window(model, min_range, max_range)
    step = CHUNK_PACKETS
    if len(packets) <= step:
        return _decode_chunk(packets, packet_time, index, tables, lo, hi), problems

    def chunk(i: int) -> DecodedPoints:
        return _decode_chunk(packets[i:i + step], packet_time[i:i + step], index[i:i + step], tables, lo, hi)

    starts = range(0, len(packets), step)
    parts = [chunk(i) for i in starts]
    return DecodedPoints.concatenate(parts), problems


CHUNK_PACKETS = 160  # small enough for the working set to stay in cache

def _decode_chunk(
    packets: np.ndarray, packet_time: np.ndarray, index: np.ndarray, tables: _ModelTables, lo: int, hi: int,
) -> DecodedPoints:
    model = tables.model
    fields = PacketFields(packets)
    n = len(packets)
    distance_raw, reflectivity_raw = _channel_views(packets)
    dual = fields.return_mode == RETURN_DUAL
    any_dual = bool(dual.any())
    rate = _packet_rotation_rate(fields.azimuth, tables.durations, dual)

    keep = distance_raw >= lo
    keep &= distance_raw <= hi
    if any_dual:
        types, duplicate = _return_types(fields.return_mode, distance_raw, reflectivity_raw, dual)
        keep &= ~duplicate.reshape(n, 384)

    # dense over every slot (most hold a return), compacted once at the end; gathers use np.take
    # with intp indices, several times faster than fancy indexing with small integer types
    delay = np.where(dual[:, None], tables.pair_delay, tables.single_delay) if any_dual else tables.single_delay
    az = fields.azimuth.astype(np.float32)[:, :, None] + (rate[:, None] * delay).reshape(n, 12, 32)
    az += np.float32(AZIMUTH_UNITS)  # added after the delay term, in this order, as the driver rounds
    az += np.float32(0.5)
    index_az = az.astype(np.int32).reshape(n, 384)  # floor: values are positive
    index_az -= AZIMUTH_UNITS
    index_az[index_az >= AZIMUTH_UNITS] -= AZIMUTH_UNITS

    # per-slot constants applied densely by broadcasting (no gathers), then each result compacted once
    distance_dense = np.multiply(distance_raw, np.float32(model.distance_resolution_m), dtype=np.float32)
    xy_dense = distance_dense * tables.cos_omega
    z_dense = distance_dense * tables.sin_omega
    z_dense += tables.vert_offset
    if any_dual:
        firing_dense = np.where(dual[:, None], tables.pair, tables.single)
    else:
        firing_dense = tables.single
    time_dense = packet_time[:, None] + firing_dense

    flat = np.flatnonzero(keep)
    p = flat // 384
    bc = flat - p * 384
    azimuth = np.take(index_az, flat)
    columns = np.empty((3, len(flat)), dtype=np.float32)  # (M, 3) in Fortran order: rows written whole
    xy = np.take(xy_dense, flat)
    cos_t, nsin_t = np.take(_COS, azimuth), np.take(_NSIN, azimuth)
    if tables.cos_rc is not None:
        cos_rc, sin_rc = np.take(tables.cos_rc, bc), np.take(tables.sin_rc, bc)
        cos_t, nsin_t = cos_t * cos_rc - nsin_t * sin_rc, nsin_t * cos_rc + cos_t * sin_rc
    np.multiply(xy, cos_t, out=columns[0])
    np.multiply(xy, nsin_t, out=columns[1])
    np.take(z_dense, flat, out=columns[2])
    if tables.horiz_offset is not None:
        ho = np.take(tables.horiz_offset, bc)
        columns[0] -= ho * nsin_t
        columns[1] += ho * cos_t
    if any_dual:
        return_type = np.take(types, flat)
    else:
        mode = fields.return_mode
        if (mode == mode[0]).all():
            return_type = np.full(len(flat), LAST if mode[0] == RETURN_LAST else STRONGEST, dtype=np.uint8)
        else:
            return_type = np.take(np.where(mode == RETURN_LAST, LAST, STRONGEST).astype(np.uint8), p)

    points = DecodedPoints(
        xyz=columns.T,
        intensity=np.take(np.ascontiguousarray(reflectivity_raw), flat),
        ring=np.take(tables.ring, bc),
        laser=np.take(tables.laser, bc),
        azimuth=azimuth.astype(np.uint16),
        distance=np.take(distance_dense, flat),
        time=np.take(time_dense, flat),
        return_type=return_type,
        packet=p + index[0] if index[-1] - index[0] == n - 1 else np.take(index, p),
        channel=bc.astype(np.int16),
    )
    return points


_SLOT_DTYPE = np.dtype([("distance", "<u2"), ("reflectivity", "u1")])


def _channel_views(raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 384) distance and reflectivity; one contiguous copy of the 96 data bytes of each block
    viewed as 3-byte slots is several times faster than reshaping the nested structured field."""
    n = len(raw)
    slots = np.ascontiguousarray(raw[:, :1200].reshape(n, 12, 100)[:, :, 4:]).view(_SLOT_DTYPE).reshape(n, 384)
    return slots["distance"].copy(), slots["reflectivity"]


_TURN = np.deg2rad(np.arange(AZIMUTH_UNITS + 1) * 0.01)
_COS = np.cos(_TURN).astype(np.float32)
_NSIN = (-np.sin(_TURN)).astype(np.float32)  # y = -xy·sin θ in the ROS frame


@dataclass
class _ModelTables:
    """Per-model lookup tables for the hot path, built once per model object."""

    model: SensorModel
    single: np.ndarray  # (384,) float64 firing offsets
    pair: np.ndarray
    durations: tuple[np.float32, np.float32]  # first to last block, single and dual (float32 as the driver)
    single_delay: np.ndarray  # (384,) float32 delay after the block's first firing
    pair_delay: np.ndarray
    # the rest per slot (block * 32 + channel), (384,)
    laser: np.ndarray
    ring: np.ndarray
    cos_omega: np.ndarray
    sin_omega: np.ndarray
    vert_offset: np.ndarray
    cos_rc: np.ndarray | None
    sin_rc: np.ndarray | None
    horiz_offset: np.ndarray | None
    kernel_args: tuple | None = None  # the same tables packed for kernels.decode, built on first use


_TABLE_CACHE: dict[int, _ModelTables] = {}


def _tables(model: SensorModel) -> _ModelTables:
    cached = _TABLE_CACHE.get(id(model))
    if cached is not None and cached.model is model:
        return cached
    single, pair = model.firing_offsets_s(False), model.firing_offsets_s(True)
    s32, p32 = single.astype(np.float32), pair.astype(np.float32)
    omega = np.deg2rad(model.vert_angles_deg)
    rc = np.deg2rad(model.rot_corrections_deg)
    laser = np.tile(model.laser_of_channel, 12)
    tables = _ModelTables(
        model=model, single=single.ravel(), pair=pair.ravel(),
        durations=(s32[11, 0] - s32[0, 0], p32[11, 0] - p32[0, 0]),
        single_delay=(s32 - s32[:, :1]).ravel(), pair_delay=(p32 - p32[:, :1]).ravel(),
        laser=laser.astype(np.uint8), ring=model.rings[laser],
        cos_omega=np.cos(omega).astype(np.float32)[laser], sin_omega=np.sin(omega).astype(np.float32)[laser],
        vert_offset=model.vert_offsets_m.astype(np.float32)[laser],
        cos_rc=np.cos(rc).astype(np.float32)[laser] if np.any(rc) else None,
        sin_rc=np.sin(rc).astype(np.float32)[laser] if np.any(rc) else None,
        horiz_offset=model.horiz_offsets_m.astype(np.float32)[laser] if np.any(model.horiz_offsets_m) else None,
    )
    if len(_TABLE_CACHE) > 32:
        _TABLE_CACHE.clear()
    _TABLE_CACHE[id(model)] = tables
    return tables


def _kernel_tables(tables: _ModelTables) -> tuple:
    """The tables as kernels.decode takes them: (slot32, slot64, ring, laser, cos, nsin, scalars,
    has_rc, has_ho); rows of slot32 are the kernels.ROW_* constants."""
    if tables.kernel_args is None:
        zeros = np.zeros(384, np.float32)
        slot32 = np.stack([
            tables.single_delay, tables.pair_delay, tables.cos_omega, tables.sin_omega, tables.vert_offset,
            zeros if tables.cos_rc is None else tables.cos_rc, zeros if tables.sin_rc is None else tables.sin_rc,
            zeros if tables.horiz_offset is None else tables.horiz_offset,
        ]).astype(np.float32)
        slot64 = np.ascontiguousarray(np.stack([tables.single, tables.pair]), dtype=np.float64)
        scalars = np.array([tables.model.distance_resolution_m, *tables.durations], dtype=np.float32)
        tables.kernel_args = (
            slot32, slot64, np.ascontiguousarray(tables.ring, np.uint16), np.ascontiguousarray(tables.laser),
            _COS, _NSIN, scalars, tables.cos_rc is not None, tables.horiz_offset is not None,
        )
    return tables.kernel_args


_KERNELS: ModuleType | None = None
_NUMBA_ERROR: str | None = None


def load_kernels() -> ModuleType:
    """kernels.py, imported on first use: importing numba costs a few tenths of a second."""
    global _KERNELS
    if _KERNELS is None:
        from . import kernels

        _KERNELS = kernels
    return _KERNELS


def numba_error() -> str | None:
    """Why the numba kernels cannot be imported, or None when they can (tried once)."""
    global _NUMBA_ERROR
    if _KERNELS is None and _NUMBA_ERROR is None:
        try:
            load_kernels()
        except ImportError as err:
            _NUMBA_ERROR = str(err) or type(err).__name__
    return _NUMBA_ERROR


class KernelDecoder:
    """The numba decoder bound to one model, time source and range window, so that a call per scan
    costs little more than the kernel itself."""

    def __init__(self, model: SensorModel, time_source: str = "host", min_range: float = DEFAULT_MIN_RANGE,
                 max_range: float = DEFAULT_MAX_RANGE):
        check_time_source(time_source)
        self.kernels = load_kernels()
        self.sensor_time = time_source == "sensor"
        lo, hi = range_window(model, min_range, max_range)
        self._args = (lo, hi, *_kernel_tables(_tables(model)))

    def _inputs(self, raw: np.ndarray, stamps_s: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, int]:
        """C-contiguous uint8 packets and float64 stamps (the kernels' one compiled signature), time mode."""
        raw = np.ascontiguousarray(raw, dtype=np.uint8)
        if stamps_s is None:
            return raw, _NO_STAMPS, self.kernels.TIME_SENSOR_ONLY
        mode = self.kernels.TIME_SENSOR if self.sensor_time else self.kernels.TIME_HOST
        return raw, np.ascontiguousarray(stamps_s, dtype=np.float64), mode

    def points(self, raw: np.ndarray, stamps_s: np.ndarray | None) -> tuple[DecodedPoints, PacketProblems]:
        """What decode_packets returns, in exactly sized arrays."""
        raw, stamps, mode = self._inputs(raw, stamps_s)
        (xyz, intensity, ring, laser, azimuth, time, return_type, distance, packet, channel, status, bad,
         _) = self.kernels.decode(raw, stamps, mode, *self._args)
        points = DecodedPoints(
            xyz=xyz.T, intensity=intensity, ring=ring, laser=laser, azimuth=azimuth, distance=distance,
            time=time, return_type=return_type, packet=packet, channel=channel,
        )
        return points, self.problems(status, bad)

    def into(
        self, raw: np.ndarray, stamps_s: np.ndarray, out: tuple[np.ndarray, ...],
    ) -> tuple[int, PacketProblems, float]:
        """Decode a scan's packets into `out` = (xyz (3, C), intensity, ring, laser, azimuth, time,
        return_type), C ≥ 384 × packets; returns (points written, problems, time of the last packet)."""
        raw, stamps, mode = self._inputs(raw, stamps_s)
        m, status, bad, last_time = self.kernels.decode_into(raw, stamps, mode, *self._args, *out)
        return m, self.problems(status, bad), last_time

    def problems(self, status: np.ndarray, bad: int) -> PacketProblems:
        """The kernel's per-packet status as check_packets reports it."""
        problems = PacketProblems()
        if bad:
            problems.bad_flag.extend(np.flatnonzero(status == self.kernels.BAD_FLAG).tolist())
            problems.bad_azimuth.extend(np.flatnonzero(status == self.kernels.BAD_AZIMUTH).tolist())
            problems.bad_header.extend(np.flatnonzero(status == self.kernels.BAD_HEADER).tolist())
        return problems


_NO_STAMPS = np.zeros(0, np.float64)


def beam_geometry(model: SensorModel, azimuth_cdeg: np.ndarray, laser: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Origin and unit direction of each beam, so that point = origin + distance * direction.

    The simulator casts its rays with this, and the encoder inverts it, so both agree with the decoder.
    """
    omega = np.deg2rad(model.vert_angles_deg)[laser]
    theta = np.deg2rad(np.asarray(azimuth_cdeg, np.float64) * 0.01) - np.deg2rad(model.rot_corrections_deg)[laser]
    vo = model.vert_offsets_m[laser]
    ho = model.horiz_offsets_m[laser]
    cos_t, sin_t, cos_o, sin_o = np.cos(theta), np.sin(theta), np.cos(omega), np.sin(omega)
    direction = np.stack([cos_o * cos_t, -cos_o * sin_t, sin_o], axis=-1)
    origin = np.stack([ho * sin_t, ho * cos_t, np.broadcast_to(vo, theta.shape)], axis=-1)
    return origin, direction
