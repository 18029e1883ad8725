"""Numba kernels for the field cameras' coarse-to-fine upsampling: a cell-wise bilinear pass.

A 1280×720 `cv2.remap` costs 4-8 ms however small its source, and a moving field frame needed ten of them
to bring the warping renderer's coarse grid (light, depth, image motion) and its per-cell canvas mapping to
every pixel. Upsampling by a whole cell is separable: interpolate a coarse row once, then each pixel from two
of its values, a millisecond per channel. The weights are exact where OpenCV rounds them to 1/32 px; the
remap forms (`warp.WarpRenderer.render`, `camera.CameraSim.motion_blur` of ideal cameras) are the references
the tests compare these with. (Motion-blur rounds stay `cv2.remap`: its SIMD gathers beat a numba loop.)
"""

from __future__ import annotations

import numpy as np
from numba import njit

_F = np.float32
_KERNEL = dict(cache=True, nogil=True, error_model="numpy")


@njit(**_KERNEL)
def grid_bilinear(grid, cell, height, width):
    """Planar (C, gh, gw) values at every `cell`-th pixel → (C, height, width): bilinear inside each cell (the
    value at pixel (y, x) is the grid's at (y / cell, x / cell))."""
    nc, gh, gw = grid.shape
    out = np.empty((nc, height, width), np.float32)
    inv = _F(1.0) / _F(cell)
    one = _F(1.0)
    col = np.empty(width, np.int64)
    wx = np.empty(width, np.float32)
    for x in range(width):
        col[x] = min(x // cell, gw - 2)
        wx[x] = _F(x - col[x] * cell) * inv
    row = np.empty(gw, np.float32)
    for c in range(nc):
        for y in range(height):
            i = min(y // cell, gh - 2)
            fy = _F(y - i * cell) * inv
            for j in range(gw):
                row[j] = grid[c, i, j] * (one - fy) + grid[c, i + 1, j] * fy
            for x in range(width):
                j = col[x]
                out[c, y, x] = row[j] * (one - wx[x]) + row[j + 1] * wx[x]
    return out


@njit(**_KERNEL)
def block_bilinear(blocks, cell, height, width):
    """Per-cell corner values in 2×2 blocks ((2 ch, 2 cw): cell (i, j)'s corner (dy, dx) at [2i+dy, 2j+dx])
    → (height, width): bilinear inside each cell from its own four corners."""
    out = np.empty((height, width), np.float32)
    inv = _F(1.0) / _F(cell)
    one = _F(1.0)
    cw = width // cell
    for y in range(height):
        i = y // cell
        fy = _F(y - i * cell) * inv
        for j in range(cw):
            left = blocks[2 * i, 2 * j] * (one - fy) + blocks[2 * i + 1, 2 * j] * fy
            right = blocks[2 * i, 2 * j + 1] * (one - fy) + blocks[2 * i + 1, 2 * j + 1] * fy
            for k in range(cell):
                fx = _F(k) * inv
                out[y, j * cell + k] = left * (one - fx) + right * fx
    return out


@njit(**_KERNEL)
def capsules_hit(o, d, a, b, r):
    """Nearest hit (t, inf = none; part index; unit normal) of rays o[i] + t d[i] with capsules a[i, k]-b[i, k]
    of radius r[k] (the walking person's body, posed at each ray's time): `person._capsule`'s loop form."""
    n, parts = d.shape[0], r.shape[0]
    best = np.full(n, np.inf)
    part = np.full(n, -1, np.int64)
    normal = np.zeros((n, 3))
    for i in range(n):
        for k in range(parts):
            bax, bay, baz = b[i, k, 0] - a[i, k, 0], b[i, k, 1] - a[i, k, 1], b[i, k, 2] - a[i, k, 2]
            oax, oay, oaz = o[i, 0] - a[i, k, 0], o[i, 1] - a[i, k, 1], o[i, 2] - a[i, k, 2]
            dx, dy, dz = d[i, 0], d[i, 1], d[i, 2]
            baba = bax * bax + bay * bay + baz * baz
            bard = bax * dx + bay * dy + baz * dz
            baoa = bax * oax + bay * oay + baz * oaz
            rdoa = dx * oax + dy * oay + dz * oaz
            oaoa = oax * oax + oay * oay + oaz * oaz
            qa = baba - bard * bard
            qb = baba * rdoa - baoa * bard
            qc = baba * oaoa - baoa * baoa - r[k] * r[k] * baba
            h = qb * qb - qa * qc
            if h < 0:
                continue
            t = np.inf
            yb = 0.0
            if qa > 1e-12:
                t_body = (-qb - np.sqrt(h)) / qa
                yb = baoa + t_body * bard
                if 0 < yb < baba and t_body > 0:
                    t = t_body
            if not np.isfinite(t):  # an end cap
                if yb <= 0 or qa <= 1e-12:
                    cx, cy, cz = oax, oay, oaz
                else:
                    cx, cy, cz = o[i, 0] - b[i, k, 0], o[i, 1] - b[i, k, 1], o[i, 2] - b[i, k, 2]
                cb = dx * cx + dy * cy + dz * cz
                hc = cb * cb - (cx * cx + cy * cy + cz * cz - r[k] * r[k])
                if hc > 0:
                    tc = -cb - np.sqrt(hc)
                    if tc > 0:
                        t = tc
            if t < best[i]:
                best[i] = t
                part[i] = k
                px, py, pz = o[i, 0] + t * dx, o[i, 1] + t * dy, o[i, 2] + t * dz
                s = ((px - a[i, k, 0]) * bax + (py - a[i, k, 1]) * bay + (pz - a[i, k, 2]) * baz) / max(baba, 1e-12)
                s = min(max(s, 0.0), 1.0)
                nx, ny, nz = px - a[i, k, 0] - s * bax, py - a[i, k, 1] - s * bay, pz - a[i, k, 2] - s * baz
                norm = max(np.sqrt(nx * nx + ny * ny + nz * nz), 1e-12)
                normal[i, 0], normal[i, 1], normal[i, 2] = nx / norm, ny / norm, nz / norm
    return best, part, normal
