"""Stream health from packet headers alone: rates, rotation, return mode and lost packets.

Both `litmap info` and the recorder's live drop counter use this, so a recording is judged the same way
while it is made and after.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from calib.lidar_models import MODEL_BY_PRODUCT_ID

from .packet import RETURN_MODE_NAMES, PacketFields

HOUR_US = 3_600_000_000


def header_fields(raw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What the health figures need of each packet: first-block azimuth, sensor µs, return mode, product byte
    (small arrays, so long recordings can be judged without keeping their packets)."""
    fields = PacketFields(raw)
    return fields.azimuth[:, 0].copy(), fields.timestamp, fields.return_mode.copy(), fields.product_id.copy()


def count_lost(steps: np.ndarray, nominal: float) -> tuple[int, int]:
    """(missing packets, number of gaps) for steps that are whole multiples of a nominal step."""
    if nominal <= 0 or len(steps) == 0:
        return 0, 0
    k = np.rint(steps / nominal)
    gaps = (steps > 1.5 * nominal) & (k > 1)
    return int((k[gaps] - 1).sum()), int(gaps.sum())


def velodyne_stats(
    first_azimuth: np.ndarray, sensor_us: np.ndarray, stamps: np.ndarray, modes: np.ndarray, products: np.ndarray,
) -> dict[str, Any]:
    """Rates, rotation, return mode and packet-loss estimates from per-packet fields."""
    n = len(stamps)
    out: dict[str, Any] = {"packets": n}
    if n == 0:
        return out
    span = float(stamps[-1] - stamps[0])
    out["time_span_s"] = span
    out["packet_rate_hz"] = (n - 1) / span if span > 0 else None
    mode_values, mode_counts = np.unique(modes, return_counts=True)
    mode = int(mode_values[np.argmax(mode_counts)])
    out["return_mode"] = RETURN_MODE_NAMES.get(mode, f"0x{mode:02X} (unset: strongest assumed)")
    prod_values, prod_counts = np.unique(products, return_counts=True)
    prod = int(prod_values[np.argmax(prod_counts)])
    out["product_byte"] = f"0x{prod:02X}"
    out["product_byte_model"] = MODEL_BY_PRODUCT_ID[prod].name if prod in MODEL_BY_PRODUCT_ID else "unknown"
    if n < 2:
        return out
    us = sensor_us.astype(np.int64)
    dt_us = np.diff(us)
    dt_us[dt_us < -HOUR_US // 2] += HOUR_US  # the sensor clock restarts at the top of each hour
    daz = (np.diff(first_azimuth.astype(np.int64)) + 36000) % 36000
    nominal_dt = float(np.median(dt_us))
    nominal_daz = float(np.median(daz))
    lost_t, gaps_t = count_lost(dt_us.astype(np.float64), nominal_dt)
    lost_a, gaps_a = count_lost(daz.astype(np.float64), nominal_daz)
    lost = max(lost_t, lost_a)
    out["packet_interval_us"] = nominal_dt
    out["lost_packets_by_timestamp"] = lost_t
    out["lost_packets_by_azimuth"] = lost_a
    out["estimated_lost_packets"] = lost
    out["estimated_loss_percent"] = 100.0 * lost / (n + lost)
    out["sensor_time_gaps"] = gaps_t
    sensor_span = float(dt_us.sum()) * 1e-6
    if sensor_span > 0 and nominal_dt > 0:
        turns = float(daz[daz <= 1.5 * nominal_daz].sum() + nominal_daz * lost_a) / 36000.0
        out["rotation_hz"] = turns / sensor_span
        out["rpm"] = 60.0 * turns / sensor_span
    host_dt = np.diff(stamps)
    big = np.flatnonzero(host_dt > max(10 * nominal_dt * 1e-6, 0.05))
    out["receive_gaps"] = [
        {"after_s": float(stamps[i] - stamps[0]), "length_s": float(host_dt[i])}
        for i in big[np.argsort(host_dt[big])[::-1][:5]]
    ]
    return out


def stream_stats(stamps: np.ndarray) -> dict[str, Any]:
    """Count, rate and dropped frames of a camera-like stream from its stamps (s)."""
    stamps = np.sort(np.asarray(stamps, dtype=np.float64))
    out: dict[str, Any] = {"messages": len(stamps)}
    if len(stamps) < 2:
        return out
    dt = np.diff(stamps)
    nominal = float(np.median(dt))
    span = float(stamps[-1] - stamps[0])
    lost, gaps = count_lost(dt, nominal)
    out.update(time_span_s=span, rate_hz=(len(stamps) - 1) / span if span > 0 else None,
               interval_ms=nominal * 1e3, gaps=gaps, estimated_dropped=lost,
               largest_gap_s=float(dt.max()))
    return out
