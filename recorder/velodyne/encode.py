"""Ranges or decoded points → byte-exact data packets: the simulator's output stage, and the decoder's check."""

from __future__ import annotations

import numpy as np

from calib.lidar_models import BLOCKS_PER_PACKET, CHANNELS_PER_BLOCK, SensorModel, get_model

from .decode import LAST, STRONGEST, DecodedPoints, beam_geometry
from .packet import RETURN_DUAL, RETURN_STRONGEST, build_packets

MAX_DISTANCE_UNITS = 0xFFFF


def to_distance_units(distance_m: np.ndarray, model: SensorModel) -> np.ndarray:
    """Metres → the packet's integer units; NaN, ≤ 0 and out-of-range values become 0 (no return)."""
    d = np.nan_to_num(np.asarray(distance_m, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    units = np.rint(d / model.distance_resolution_m)
    units[(units <= 0) | (units > MAX_DISTANCE_UNITS)] = 0
    return units.astype(np.uint16)


def encode_ranges(
    model: SensorModel,
    azimuth_cdeg: np.ndarray,
    distance_m: np.ndarray,
    reflectivity: np.ndarray,
    timestamp_us: np.ndarray,
    return_mode: int = RETURN_STRONGEST,
    product_id: int | None = None,
) -> np.ndarray:
    """Block azimuths (N, 12) in 0.01°, ranges and reflectivities (N, 12, 32) → (N, 1206) uint8.

    For dual return, blocks 2k / 2k+1 must already hold the last / strongest pair (`pack_dual_returns`).
    """
    return build_packets(
        azimuth=np.asarray(azimuth_cdeg, dtype=np.int64) % 36000,
        distance=to_distance_units(distance_m, model),
        reflectivity=np.asarray(reflectivity, dtype=np.uint8),
        timestamp_us=np.asarray(timestamp_us, dtype=np.int64) % 3_600_000_000,
        return_mode=return_mode,
        product_id=model.product_id if product_id is None else product_id,
    )


def pack_dual_returns(
    last: tuple[np.ndarray, np.ndarray],
    strongest: tuple[np.ndarray, np.ndarray],
    second: tuple[np.ndarray, np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """(distance, reflectivity) of the last, strongest and second-strongest returns, each (N, 6, 32),
    → (N, 12, 32) blocks filled as the manuals say: the even block holds the last return, the odd block
    the strongest, or the second strongest when the strongest is the last; with one return, both blocks
    hold it.
    """
    strongest_is_last = np.asarray(strongest[0]) == np.asarray(last[0])
    has_second = np.nan_to_num(np.asarray(second[0], dtype=np.float64)) > 0
    use_second = strongest_is_last & has_second
    n = np.asarray(last[0]).shape[0]
    distance = np.empty((n, BLOCKS_PER_PACKET, CHANNELS_PER_BLOCK), dtype=np.float64)
    reflectivity = np.empty(distance.shape, dtype=np.uint8)
    distance[:, 0::2], reflectivity[:, 0::2] = last
    distance[:, 1::2] = np.where(use_second, second[0], strongest[0])
    reflectivity[:, 1::2] = np.where(use_second, second[1], strongest[1])
    return distance, reflectivity


def encode_points(
    points: DecodedPoints,
    model: SensorModel,
    azimuth_cdeg: np.ndarray,
    timestamp_us: np.ndarray,
    return_mode: int | np.ndarray,
    product_id: int | np.ndarray | None = None,
) -> np.ndarray:
    """Decoded points back into their packets' slots (ranges recovered from xyz through the beam model).

    Block azimuths and timestamps (N, 12) / (N,) are per packet, not per point, so they are passed in.
    A dual-return pair that the decoder merged into one point is written to both blocks again.
    """
    n = len(azimuth_cdeg)
    origin, direction = beam_geometry(model, points.azimuth, points.laser)
    distance = np.einsum("ij,ij->i", points.xyz.astype(np.float64) - origin, direction)
    dist = np.zeros((n, BLOCKS_PER_PACKET * CHANNELS_PER_BLOCK))
    refl = np.zeros(dist.shape, dtype=np.uint8)
    dist[points.packet, points.channel] = distance
    refl[points.packet, points.channel] = points.intensity
    dist = dist.reshape(n, BLOCKS_PER_PACKET, CHANNELS_PER_BLOCK)
    refl = refl.reshape(dist.shape)

    merged = np.zeros(dist.shape, dtype=bool)
    merged.reshape(n, -1)[points.packet, points.channel] = points.return_type == (LAST | STRONGEST)
    dual = np.broadcast_to(np.asarray(return_mode) == RETURN_DUAL, (n,))
    even_merged = merged[:, 0::2] & (dist[:, 1::2] == 0) & dual[:, None, None]
    dist[:, 1::2] = np.where(even_merged, dist[:, 0::2], dist[:, 1::2])
    refl[:, 1::2] = np.where(even_merged, refl[:, 0::2], refl[:, 1::2])
    return build_packets(
        azimuth=azimuth_cdeg,
        distance=to_distance_units(dist, model),
        reflectivity=refl,
        timestamp_us=timestamp_us,
        return_mode=return_mode,
        product_id=model.product_id if product_id is None else product_id,
    )




def synthetic_puck(seconds: float = 2.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Puck Hi-Res packets of a 10 Hz spin in a room (ranges 1–30 m), for runs without real data."""
    model = get_model("Puck Hi-Res")
    rng = np.random.default_rng(seed)
    n = int(seconds * 754)
    offsets = model.firing_offsets_s(False)
    t_us = np.arange(n) * 1327.104
    block_t = t_us[:, None] + offsets[:, 0][None, :] * 1e6
    azimuth = np.rint(block_t * 1e-6 * 36000 * 10).astype(np.int64) % 36000
    distance = rng.uniform(1, 30, (n, 12, 32))
    distance[rng.random(distance.shape) < 0.03] = 0
    reflectivity = rng.integers(0, 255, distance.shape)
    raw = encode_ranges(model, azimuth, distance, reflectivity, t_us.astype(np.int64))
    return raw, 1.7e9 + t_us * 1e-6 + 0.0013


__all__ = ["encode_ranges", "encode_points", "pack_dual_returns", "synthetic_puck", "to_distance_units", "STRONGEST"]
