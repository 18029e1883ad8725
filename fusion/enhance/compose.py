"""The enhanced frame from the network's maps: the model's full-resolution steps, outside onnxruntime.

The exported graph ends at 1/8 and 1/4 of the frame (`tools.enhancer.net.Uint8Frames`); what is left is per pixel
and channel

    out = up(frame_gain) · frame + up(quarter) + up(eighth) + residual[block sub-pixel]

(the residual's block read from its map's shape: 4 for the fine branch, 8 for a model without one),
with `up` PyTorch's bilinear interpolation (align_corners=False), clamped to 0..255.49 and truncated to
uint8 (the graph added the half that makes truncation round). In onnxruntime those three interpolations,
the pixel shuffle and the layout changes took 60 % of a frame's time; here they are one pass that blends
the coarse rows once per output row. `compose_numpy` is its reference (same maths, whole arrays).
"""

from __future__ import annotations

import numpy as np
from numba import njit

TOP = 255.49  # the clamp before truncation: 255.49 + nothing rounds to 255


@njit(cache=True, nogil=True, error_model="numpy")
def _taps(n_out: int, n_in: int):
    """Bilinear taps of PyTorch's align_corners=False interpolation from n_in to n_out samples."""
    i0 = np.empty(n_out, np.int64)
    i1 = np.empty(n_out, np.int64)
    lam = np.empty(n_out, np.float32)
    scale = n_in / n_out
    for k in range(n_out):
        src = max((k + 0.5) * scale - 0.5, 0.0)
        a = int(src)
        i0[k] = a
        i1[k] = min(a + 1, n_in - 1)
        lam[k] = np.float32(src - a)
    return i0, i1, lam


@njit(cache=True, nogil=True, error_model="numpy", fastmath=True)
def compose(frame, frame_gain, quarter, eighth, residual, out):
    """`frame` (H, W, C) uint8; `frame_gain`, `eighth` (C, H/f, W/f), `quarter` (C, 2H/f, 2W/f),
    `residual` (C·r·r, H/r, W/r) float32 (r: its block) → `out` (H, W, C) uint8. (fastmath: the sums
    may be reordered, which moves one value in 10⁵ by a level against `compose_numpy`.)"""
    h, w, n_ch = frame.shape
    hb, wb = frame_gain.shape[1], frame_gain.shape[2]
    hq, wq = quarter.shape[1], quarter.shape[2]
    rfold = h // residual.shape[1]  # the residual's own block (the fine branch's, 4)
    bx0, bx1, blx = _taps(w, wb)
    qx0, qx1, qlx = _taps(w, wq)
    by0, by1, bly = _taps(h, hb)
    qy0, qy1, qly = _taps(h, hq)
    row_gain = np.empty((wb, n_ch), np.float32)  # the coarse rows blended to output row y
    row_eighth = np.empty((wb, n_ch), np.float32)
    row_quarter = np.empty((wq, n_ch), np.float32)
    top = np.float32(TOP)
    zero = np.float32(0.0)
    planes = rfold * rfold
    for y in range(h):
        a, b, t = by0[y], by1[y], bly[y]
        for c in range(n_ch):
            for q in range(wb):
                g = frame_gain[c, a, q]
                row_gain[q, c] = g + t * (frame_gain[c, b, q] - g)
                e = eighth[c, a, q]
                row_eighth[q, c] = e + t * (eighth[c, b, q] - e)
        a, b, t = qy0[y], qy1[y], qly[y]
        for c in range(n_ch):
            for q in range(wq):
                m = quarter[c, a, q]
                row_quarter[q, c] = m + t * (quarter[c, b, q] - m)
        block_row = y // rfold
        sub = (y % rfold) * rfold
        for col in range(w // rfold):
            for j in range(rfold):  # pixel x = col·rfold + j takes plane sub + j of the residual's block
                x = col * rfold + j
                p, pn, lp = bx0[x], bx1[x], blx[x]
                r, rn, lr = qx0[x], qx1[x], qlx[x]
                for c in range(n_ch):
                    g = row_gain[p, c] + lp * (row_gain[pn, c] - row_gain[p, c])
                    e = row_eighth[p, c] + lp * (row_eighth[pn, c] - row_eighth[p, c])
                    m = row_quarter[r, c] + lr * (row_quarter[rn, c] - row_quarter[r, c])
                    v = g * np.float32(frame[y, x, c]) + m + e + residual[c * planes + sub + j, block_row, col]
                    out[y, x, c] = np.uint8(min(max(v, zero), top))


def _up_numpy(t: np.ndarray, h: int, w: int) -> np.ndarray:
    """(C, h', w') → (C, h, w), bilinear as PyTorch's align_corners=False."""
    def taps(n_out, n_in):
        src = np.maximum((np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5, 0.0)
        i0 = src.astype(np.int64)
        return i0, np.minimum(i0 + 1, n_in - 1), (src - i0).astype(np.float32)

    y0, y1, ly = taps(h, t.shape[1])
    x0, x1, lx = taps(w, t.shape[2])
    rows = t[:, y0] + ly[None, :, None] * (t[:, y1] - t[:, y0])
    return rows[:, :, x0] + lx * (rows[:, :, x1] - rows[:, :, x0])


def compose_numpy(frame: np.ndarray, frame_gain: np.ndarray, quarter: np.ndarray, eighth: np.ndarray,
                  residual: np.ndarray) -> np.ndarray:
    """The reference of `compose`."""
    h, w, n_ch = frame.shape
    fold = h // residual.shape[1]
    shuffled = residual.reshape(n_ch, fold, fold, h // fold, w // fold).transpose(0, 3, 1, 4, 2).reshape(n_ch, h, w)
    out = (_up_numpy(frame_gain, h, w) * frame.transpose(2, 0, 1).astype(np.float32) + _up_numpy(quarter, h, w)
           + _up_numpy(eighth, h, w) + shuffled)
    return np.clip(out, 0.0, TOP).astype(np.uint8).transpose(1, 2, 0)
