"""The enhanced frame from the network's maps: the model's full-resolution steps, outside onnxruntime.

The exported graph ends at 1/8 and 1/4 of the frame (`tools.enhancer.net.Uint8Frames`); what is left is per pixel
and channel

    out = up(frame_gain) · frame + up(quarter) + up(eighth) + residual[block sub-pixel]

(the residual's block read from its map's shape: 4 for the fine branch, 8 for a model without one),
with `up` PyTorch's bilinear interpolation (align_corners=False), clamped to 0..255.49 and truncated to
uint8 (the graph added the half that makes truncation round). In onnxruntime those three interpolations,
the pixel shuffle and the layout changes took 60 % of a frame's time; here the coarse maps' rows are
interpolated to the frame's width once, and each output row is then one contiguous pass.
`compose_numpy` is its reference (same maths, whole arrays).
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
def _across(t, x0, x1, lx, out):
    """(C, h, w') coarse map → `out` (h, W·C): each coarse row interpolated to the frame's width, its
    channels interleaved as the frame's are."""
    n_ch, hc = t.shape[0], t.shape[1]
    for a in range(hc):
        row = out[a]
        for c in range(n_ch):
            src = t[c, a]
            for x in range(x0.shape[0]):
                v = src[x0[x]]
                row[x * n_ch + c] = v + lx[x] * (src[x1[x]] - v)


@njit(cache=True, nogil=True, error_model="numpy")
def _residual_row(residual, y, rfold, n_ch, out):
    """Row y of the pixel-shuffled residual into `out` (W·C, interleaved): pixel x = col·r + j of block
    row y // r takes plane c·r² + (y % r)·r + j (r: the residual's block). Plane by plane, so that the
    reads run along the map's rows."""
    block_row, sub = y // rfold, (y % rfold) * rfold
    step = rfold * n_ch
    for j in range(rfold):
        for c in range(n_ch):
            src = residual[c * rfold * rfold + sub + j, block_row]
            base = j * n_ch + c
            for col in range(src.shape[0]):
                out[base + col * step] = src[col]


@njit(cache=True, nogil=True, error_model="numpy", fastmath=True)
def compose(frame, frame_gain, quarter, eighth, residual, out):
    """`frame` (H, W, C) uint8; `frame_gain`, `eighth` (C, H/f, W/f), `quarter` (C, 2H/f, 2W/f),
    `residual` (C·r·r, H/r, W/r) float32 (r: its block) → `out` (H, W, C) uint8. The coarse maps are
    first interpolated along their rows to the frame's width (a few hundred rows), so that each output
    row is one contiguous pass of blends the compiler vectorises. (fastmath: the sums may be reordered,
    which moves one value in 10⁵ by a level against `compose_numpy`.)"""
    h, w, n_ch = frame.shape
    hb, wb = frame_gain.shape[1], frame_gain.shape[2]
    hq, wq = quarter.shape[1], quarter.shape[2]
    bx0, bx1, blx = _taps(w, wb)
    qx0, qx1, qlx = _taps(w, wq)
    by0, by1, bly = _taps(h, hb)
    qy0, qy1, qly = _taps(h, hq)
    rfold = h // residual.shape[1]  # the residual's own block (the fine branch's, 4)
    wc = w * n_ch
    gain_rows = np.empty((hb, wc), np.float32)
    eighth_rows = np.empty((hb, wc), np.float32)
    quarter_rows = np.empty((hq, wc), np.float32)
    _across(frame_gain, bx0, bx1, blx, gain_rows)
    _across(eighth, bx0, bx1, blx, eighth_rows)
    _across(quarter, qx0, qx1, qlx, quarter_rows)
    res = np.empty(wc, np.float32)
    pixels = frame.reshape(h, wc)
    written = out.reshape(h, wc)
    top = np.float32(TOP)
    zero = np.float32(0.0)
    for y in range(h):
        _residual_row(residual, y, rfold, n_ch, res)
        ga, gb, t = gain_rows[by0[y]], gain_rows[by1[y]], bly[y]
        ea, eb = eighth_rows[by0[y]], eighth_rows[by1[y]]
        qa, qb, tq = quarter_rows[qy0[y]], quarter_rows[qy1[y]], qly[y]
        src, dst = pixels[y], written[y]
        for k in range(wc):
            g = ga[k] + t * (gb[k] - ga[k])
            v = g * np.float32(src[k]) + (ea[k] + t * (eb[k] - ea[k])) + (qa[k] + tq * (qb[k] - qa[k])) + res[k]
            dst[k] = np.uint8(min(max(v, zero), top))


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
