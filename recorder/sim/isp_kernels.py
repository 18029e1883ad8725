"""Numba kernel of the field camera's sensor: one pass over the photosites (see isp.py).

The loop form of `isp.sensor_raw_numpy`, giving the same bytes: every float32 operation in the reference's
order and precision (no fastmath, float32 constants, so nothing is promoted to float64 or fused).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_F = np.float32


@njit(cache=True, nogil=True, error_model="numpy")
def sensor_kernel(linear, share, mixing, gain, dark_e, row_e, column_dn, bank, oy1, ox1, oy2, ox2,
                  e_per_linear, full_well, read2, cpe, black, rows, full_code):
    h, w = linear.shape[0], linear.shape[1]
    hb, wb = bank.shape
    out = np.empty((h, w), np.uint16)
    one = _F(1.0)
    zero = _F(0.0)
    inv_sqrt2 = _F(0.70710678)
    top = _F(full_code)
    for y in range(h):
        fr = rows[y] - one
        re = row_e[y]
        by1 = (y + oy1) % hb
        by2 = (y + oy2) % hb
        j1 = ox1 % wb  # the noise bank's columns, wrapped by counting (a modulo per photosite costs a third)
        j2 = ox2 % wb
        for x in range(w):
            c = (y & 1) + (x & 1)  # RGGB: 0 R, 1 G, 2 B
            s = mixing[c, 0] * linear[y, x, 0] + mixing[c, 1] * linear[y, x, 1] + mixing[c, 2] * linear[y, x, 2]
            flick = one + share[y, x] * fr
            e = s * flick * gain[y, x] * e_per_linear
            if e > full_well:
                e = full_well
            e = e + dark_e[y, x] + re
            mean = e * cpe + black + column_dn[x]
            ep = e if e > zero else zero
            std = np.sqrt(ep + read2) * cpe
            n = (bank[by1, j1] + bank[by2, j2]) * inv_sqrt2
            j1 += 1
            if j1 == wb:
                j1 = 0
            j2 += 1
            if j2 == wb:
                j2 = 0
            v = np.rint(mean + std * n)
            if v < zero:
                v = zero
            elif v > top:
                v = top
            out[y, x] = np.uint16(v)
    return out


@njit(cache=True, nogil=True)
def lut_kernel(bgr16, lut):
    """Per-channel lookup of (H, W, 3) uint16 codes in (3, 4096) uint8 tables."""
    h, w = bgr16.shape[0], bgr16.shape[1]
    out = np.empty((h, w, 3), np.uint8)
    for y in range(h):
        for x in range(w):
            for c in range(3):
                out[y, x, c] = lut[c, bgr16[y, x, c]]
    return out
