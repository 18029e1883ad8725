"""Numba kernels for the field cameras' coarse-to-fine upsampling: a cell-wise bilinear pass.

A 1280×720 `cv2.remap` costs 4-8 ms however small its source, and a moving field frame needed ten of them
to bring the warping renderer's coarse grid (light, depth, image motion) and its per-cell canvas mapping to
every pixel. Upsampling by a whole cell is separable: interpolate a coarse row once, then each pixel from two
of its values, a millisecond per channel. The weights are exact where OpenCV rounds them to 1/32 px; the
remap forms (`warp.WarpRenderer.render`, `camera.CameraSim.motion_blur` of ideal cameras) are the references
the tests compare these with.
A motion-blur round is a remap by the image motion and an average with the unmoved image: as `cv2.remap`
after two `cv2.scaleAdd` maps and before a `cv2.addWeighted` it writes four full images, 10.4 ms a 1280×720
round here; one pass that reads the motion and writes the average takes 7.0 ms (OpenCV's SIMD gather alone
is faster, but not the chain). `motion_copies` and `motion_round` are those passes; the remap chain in
`camera.CameraSim.motion_blur` is their reference.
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


@njit(inline="always", **_KERNEL)
def _bilinear3(img, sx, sy):
    """img(sx, sy), bilinear with the border replicated: three channels."""
    h, w = img.shape[0], img.shape[1]
    sx = min(max(sx, _F(0.0)), _F(w - 1))
    sy = min(max(sy, _F(0.0)), _F(h - 1))
    x0 = min(int(sx), w - 2)
    y0 = min(int(sy), h - 2)
    tx = sx - _F(x0)
    ty = sy - _F(y0)
    one = _F(1.0)
    w00, w01 = (one - tx) * (one - ty), tx * (one - ty)
    w10, w11 = (one - tx) * ty, tx * ty
    a, b, c, d = img[y0, x0], img[y0, x0 + 1], img[y0 + 1, x0], img[y0 + 1, x0 + 1]
    return (a[0] * w00 + b[0] * w01 + c[0] * w10 + d[0] * w11, a[1] * w00 + b[1] * w01 + c[1] * w10 + d[1] * w11,
            a[2] * w00 + b[2] * w01 + c[2] * w10 + d[2] * w11)


@njit(fastmath=True, **_KERNEL)
def motion_copies(img, up, rolling, moved, coeffs, out):
    """The first motion-blur round: out(p) = mean over a in `coeffs` of img(b(p) + a·f(p)), f = up[0:2] the
    image motion over the exposure, b(p) = p − up[rolling:rolling+2]·(row share − ½) − up[moved:moved+2]
    (the rolling shutter and the move since the render; either left out when its index is < 0)."""
    h, w = img.shape[0], img.shape[1]
    n = len(coeffs)
    scale = _F(1.0) / _F(n)
    half = _F(0.5)
    zero = np.zeros((h, w), np.float32)
    rx, ry = (up[rolling], up[rolling + 1]) if rolling >= 0 else (zero, zero)
    mx, my = (up[moved], up[moved + 1]) if moved >= 0 else (zero, zero)
    for y in range(h):
        row = _F(y) / _F(h - 1) - half
        for x in range(w):
            bx = _F(x) - rx[y, x] * row - mx[y, x]
            by = _F(y) - ry[y, x] * row - my[y, x]
            fx, fy = up[0, y, x], up[1, y, x]
            r = g = b = _F(0.0)
            for k in range(n):
                a = coeffs[k]
                v0, v1, v2 = _bilinear3(img, bx + a * fx, by + a * fy)
                r += v0
                g += v1
                b += v2
            out[y, x, 0] = r * scale
            out[y, x, 1] = g * scale
            out[y, x, 2] = b * scale
    return out


@njit(fastmath=True, **_KERNEL)
def motion_round(img, up, a, out):
    """A later motion-blur round: out(p) = ½ (img(p) + img(p + a·f(p))), f = up[0:2]."""
    h, w = img.shape[0], img.shape[1]
    half = _F(0.5)
    for y in range(h):
        for x in range(w):
            v0, v1, v2 = _bilinear3(img, _F(x) + a * up[0, y, x], _F(y) + a * up[1, y, x])
            out[y, x, 0] = half * (img[y, x, 0] + v0)
            out[y, x, 1] = half * (img[y, x, 1] + v1)
            out[y, x, 2] = half * (img[y, x, 2] + v2)
    return out
