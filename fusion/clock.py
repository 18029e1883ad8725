"""The LiDAR's own clock mapped onto the host's, from a whole recording's packets.

Each packet carries the sensor's time of its first firing; the host stamps it when it arrives, after the
packet's own firing time, the network and a queueing delay that is never negative and sometimes long (the
receive thread was descheduled, a burst arrived). So the host stamp minus the sensor time is, per packet,
latency plus a positive random delay: the earliest arrivals in each second trace the clock offset, and a line
through them gives offset and drift. Cameras are stamped on the host clock, so LiDAR point times mapped
this way are comparable with frame times to well under a millisecond, where a single receive stamp can be
late by several.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BIN_S = 0.1  # an earliest arrival per tenth of a second: ~75 packets of a Puck each


@dataclass(frozen=True)
class SensorClock:
    """host = host0 + (sensor − sensor0) × rate: the sensor clock on the host's time line."""

    sensor0: float
    host0: float
    rate: float = 1.0  # host seconds per sensor second
    packets: int = 0
    residual_s: float = 0.0  # RMS scatter of the per-second earliest arrivals about the line

    @property
    def offset_s(self) -> float:
        """How far the sensor's clock read ahead of the host's at `sensor0` (s)."""
        return self.sensor0 - self.host0

    @property
    def drift_ppm(self) -> float:
        """How fast the sensor's clock runs against the host's (ppm; positive = fast)."""
        return (1.0 / self.rate - 1.0) * 1e6

    def to_host(self, sensor_s: np.ndarray | float) -> np.ndarray | float:
        return self.host0 + (np.asarray(sensor_s, np.float64) - self.sensor0) * self.rate


def fit_clock(sensor_s: np.ndarray, host_s: np.ndarray, packet_duration_s: float = 0.0,
              bin_s: float = BIN_S) -> SensorClock:
    """The sensor→host mapping from per-packet sensor times (first firing) and host receive stamps.

    `packet_duration_s` (first to last firing of a packet) is taken off the receive stamps first, since a
    packet leaves only after its last firing; what remains of the offset is the network latency."""
    sensor = np.asarray(sensor_s, np.float64)
    host = np.asarray(host_s, np.float64) - packet_duration_s
    if len(sensor) == 0:
        raise ValueError("no packets to fit the sensor clock to")
    s0 = float(sensor[0])
    rel = sensor - s0
    lag = host - sensor
    bins = np.floor(rel / bin_s).astype(np.int64)
    order = np.lexsort((lag, bins))
    first = order[np.r_[True, bins[order][1:] != bins[order][:-1]]]  # the earliest arrival of each bin
    x, y = rel[first], lag[first]
    keep = np.ones(len(x), bool)
    slope, intercept = 0.0, float(np.min(y))
    for _ in range(5):  # least squares, dropping bins whose earliest packet was itself delayed
        if keep.sum() >= 2 and np.ptp(x[keep]) > 0:
            slope, intercept = np.polyfit(x[keep], y[keep], 1)
        else:
            slope, intercept = 0.0, float(np.median(y[keep]))
        resid = y - (intercept + slope * x)
        scale = max(1.4826 * float(np.median(np.abs(resid[keep] - np.median(resid[keep])))), 1e-6)
        new = resid < 3 * scale
        if np.array_equal(new, keep):
            break
        keep = new
    resid = y[keep] - (intercept + slope * x[keep])
    # host = sensor + lag = s0 + rel + intercept + slope·rel
    return SensorClock(s0, s0 + float(intercept), 1.0 + float(slope), len(sensor),
                       float(np.sqrt(np.mean(resid ** 2))) if len(resid) else 0.0)
