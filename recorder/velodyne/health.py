"""Stream health from packet headers alone: rates, rotation, return mode and lost packets.

Both `litmap info` and the recorder's live drop counter use this, so a recording is judged the same way
while it is made and after.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from calib.lidar_models import MODEL_BY_PRODUCT_ID

from .packet import RETURN_DUAL, RETURN_MODE_NAMES, PacketFields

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


LOSS_WINDOW = 256  # steps of a stream that fix its nominal packet interval


GLITCHES = 4  # implausibly short steps (a clock glitch, a stray packet) a window may hold without harm


def nominal_step(steps: np.ndarray) -> float:
    """The step between consecutive packets when none is lost. Lost packets only lengthen steps, so the
    shortest steps are the nominal ones: the base is the fifth shortest (four glitches cannot move it),
    and the nominal the mean of the steps within 25 % of it (1327 and 1328 µs alternate; the mean keeps
    long gaps exact). It holds while at least five steps of the window are single, i.e. up to ~98 % loss
    (a median fails at 50 %)."""
    steps = steps[steps > 0]
    if len(steps) == 0:
        return 0.0
    k = min(GLITCHES, len(steps) - 1)
    base = float(np.partition(steps, k)[k])
    near = steps[np.abs(steps - base) <= 0.25 * base]
    return float(near.mean()) if len(near) else base


class LossCounter:
    """Packets missing from a stream of valid data packets, by the one rule of the recorder and `litmap info`.

    A step of the sensor's µs clock k nominal intervals long means k − 1 lost packets (azimuth steps give
    a second estimate, used when the clock does not advance). The nominal interval of each return mode
    (single, dual) is fixed from its first LOSS_WINDOW steps (`nominal_step`), so the figure depends neither
    on how the stream is batched (the recorder feeds 0.1 s slices, `info` the whole file) nor on a flood.
    Feed only valid packets (`packet.check_packets`): garbage has no clock to follow.
    """

    def __init__(self) -> None:
        self._prev: tuple[int, int, bool] | None = None  # last packet: µs, first azimuth, dual
        self._pending: dict[bool, list[np.ndarray]] = {False: [], True: []}  # (2, n) steps before the nominal
        self.nominal: dict[bool, tuple[float, float]] = {}  # dual -> (µs, 0.01°)
        self.lost_by_timestamp = self.gaps_by_timestamp = 0
        self.lost_by_azimuth = self.gaps_by_azimuth = 0
        self.turns = 0.0  # azimuth covered, in turns, gaps included (for the rotation rate)
        self.sensor_span_us = 0

    @property
    def lost(self) -> int:
        """The estimate: from the sensor clock where it advances, else from azimuth."""
        clock = any(dt > 0 for dt, _ in self.nominal.values())
        return self.lost_by_timestamp if clock or not self.nominal else self.lost_by_azimuth

    def add(self, sensor_us: np.ndarray, first_azimuth: np.ndarray, modes: np.ndarray) -> int:
        """Feed the next packets (in stream order); returns the lost packets counted so far."""
        us = np.asarray(sensor_us, np.int64)
        az = np.asarray(first_azimuth, np.int64)
        dual = np.asarray(modes) == RETURN_DUAL
        if len(us) == 0:
            return self.lost
        if self._prev is not None:
            us = np.concatenate([[self._prev[0]], us])
            az = np.concatenate([[self._prev[1]], az])
            dual = np.concatenate([[self._prev[2]], dual])
        self._prev = (int(us[-1]), int(az[-1]), bool(dual[-1]))
        dt = np.diff(us)
        dt[dt < -HOUR_US // 2] += HOUR_US  # the sensor clock restarts at the top of each hour
        daz = (np.diff(az) + 36000) % 36000
        same = dual[1:] == dual[:-1]  # a step across a return-mode switch has no nominal
        for mode in (False, True):
            sel = same & (dual[1:] == mode)
            if sel.any():
                self._steps(mode, np.stack([dt[sel], daz[sel]]))
        return self.lost

    def finish(self) -> int:
        """Count the steps still waiting for a nominal (streams shorter than LOSS_WINDOW steps)."""
        for mode, parts in self._pending.items():
            if parts:
                self._fix(mode, np.concatenate(parts, axis=1))
        return self.lost

    def _steps(self, mode: bool, steps: np.ndarray) -> None:
        if mode in self.nominal:
            self._count(mode, steps)
            return
        self._pending[mode].append(steps)
        if sum(p.shape[1] for p in self._pending[mode]) >= LOSS_WINDOW:
            self._fix(mode, np.concatenate(self._pending[mode], axis=1))

    def _fix(self, mode: bool, steps: np.ndarray) -> None:
        self._pending[mode] = []
        window = steps[:, :LOSS_WINDOW].astype(np.float64)
        self.nominal[mode] = (nominal_step(window[0]), nominal_step(window[1]))
        self._count(mode, steps)

    def _count(self, mode: bool, steps: np.ndarray) -> None:
        nominal_dt, nominal_daz = self.nominal[mode]
        dt, daz = steps[0].astype(np.float64), steps[1].astype(np.float64)
        lost_t, gaps_t = count_lost(dt, nominal_dt)
        lost_a, gaps_a = count_lost(daz, nominal_daz)
        self.lost_by_timestamp += lost_t
        self.gaps_by_timestamp += gaps_t
        self.lost_by_azimuth += lost_a
        self.gaps_by_azimuth += gaps_a
        self.turns += float(daz[daz <= 1.5 * nominal_daz].sum() + nominal_daz * lost_a) / 36000.0
        self.sensor_span_us += int(steps[0].sum())


def velodyne_stats(
    first_azimuth: np.ndarray, sensor_us: np.ndarray, stamps: np.ndarray, modes: np.ndarray, products: np.ndarray,
) -> dict[str, Any]:
    """Rates, rotation, return mode and packet-loss estimates from per-packet fields of valid packets."""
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
    loss = LossCounter()
    loss.add(sensor_us, first_azimuth, modes)
    loss.finish()
    nominal_dt, _ = loss.nominal.get(mode == RETURN_DUAL, next(iter(loss.nominal.values()), (0.0, 0.0)))
    out["packet_interval_us"] = nominal_dt
    out["lost_packets_by_timestamp"] = loss.lost_by_timestamp
    out["lost_packets_by_azimuth"] = loss.lost_by_azimuth
    out["estimated_lost_packets"] = loss.lost
    out["estimated_loss_percent"] = 100.0 * loss.lost / (n + loss.lost)
    out["sensor_time_gaps"] = loss.gaps_by_timestamp
    if loss.sensor_span_us > 0 and nominal_dt > 0:
        sensor_span = loss.sensor_span_us * 1e-6
        out["rotation_hz"] = loss.turns / sensor_span
        out["rpm"] = 60.0 * loss.turns / sensor_span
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
