"""Numba kernel of the textures' value noise (field profile): every octave of a point in one pass.

The loop form of `NoiseTables.value` / `fbm`, whose OpenCV lookup is the reference the tests compare it with:
the same lattice, wrap-around and smoothstep; the interpolation weights are exact float32 where OpenCV
rounds them to 1/32, so values differ from the reference by a small fraction of the lattice's contrast.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_F = np.float32


@njit(cache=True, nogil=True, error_model="numpy")
def fbm_kernel(u, v, inv_cells, layers, tables, octave):
    """Value noise at (u, v) for each lattice spacing 1 / inv_cells[k] on tables[layers[k]]: their
    weighted sum centred on 0 (`octave`, as fbm) or the single octave's value in 0..1."""
    n = u.shape[0]
    size = tables.shape[1] - 1
    out = np.empty(n, np.float32)
    three, two, one, half = _F(3.0), _F(2.0), _F(1.0), _F(0.5)
    k_n = inv_cells.shape[0]
    total = _F(0.0)
    w = _F(1.0)
    for _k in range(k_n):
        total += w
        w *= _F(0.6)
    scale = _F(2.0) / total
    for i in range(n):
        acc = _F(0.0)
        w = _F(1.0)
        for k in range(k_n):
            t = tables[layers[k]]
            x = u[i] * inv_cells[k]
            y = v[i] * inv_cells[k]
            x0 = np.floor(x)
            y0 = np.floor(y)
            fx = x - x0
            fy = y - y0
            fx = fx * fx * (three - two * fx)
            fy = fy * fy * (three - two * fy)
            ix = int(x0) % size
            iy = int(y0) % size
            top = t[iy, ix] * (one - fx) + t[iy, ix + 1] * fx
            bot = t[iy + 1, ix] * (one - fx) + t[iy + 1, ix + 1] * fx
            val = top * (one - fy) + bot * fy
            if octave:
                acc += w * (val - half)
            else:
                acc = val
            w *= _F(0.6)
        out[i] = acc * scale if octave else acc
    return out
