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

