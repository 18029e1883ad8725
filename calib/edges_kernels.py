"""Numba kernels of the alignment score (`edges.terms`): a refine evaluates it ~10,000 times per camera, and
in NumPy each evaluation was two dozen array passes (3.3 ms a call on a simulated LIGHT frame, much of it
per-call overhead). `edges.terms_numpy` is the reference the tests compare.

`sample_view` projects one view's points through the lens (the maths of `edges.project_points`) and samples
the image the way `cv2.remap` does (OpenCV 5's bilinear lerps in float32, border replicated), so both give
the same samples. `view_score` then computes the mutual information with the intensity bins from quantiles
read off a presorted order of the points (exactly NumPy's linear quantile) instead of partitioning the
points again on every call.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_KERNEL = dict(cache=True, nogil=True, error_model="numpy")


@njit(inline="always", **_KERNEL)
def _fma32(a, b, c):
    """a × b + c rounded once to float32, as the FMA instructions OpenCV's remap uses (the float64
    product of two float32 values is exact)."""
    return np.float32(np.float64(a) * np.float64(b) + np.float64(c))


@njit(inline="always", **_KERNEL)
def _remap(img, u, v):
    """cv2.remap(img, float32 maps, INTER_LINEAR, BORDER_REPLICATE) at one point, as OpenCV 5 computes it:
    float32 coordinates, the fractions in float32, two lerps along x and one along y by FMA."""
    h, w = img.shape
    su, sv = np.float32(u), np.float32(v)
    fu, fv = math.floor(su), math.floor(sv)
    ax, ay = np.float32(su - np.float32(fu)), np.float32(sv - np.float32(fv))
    x0, y0 = int(fu), int(fv)
    x1, y1 = x0 + 1, y0 + 1
    if x0 < 0 or y0 < 0 or x1 >= w or y1 >= h:
        x0, x1 = min(max(x0, 0), w - 1), min(max(x1, 0), w - 1)
        y0, y1 = min(max(y0, 0), h - 1), min(max(y1, 0), h - 1)
    p00, p01, p10, p11 = img[y0, x0], img[y0, x1], img[y1, x0], img[y1, x1]
    top = _fma32(ax, np.float32(p01 - p00), p00)
    bottom = _fma32(ax, np.float32(p11 - p10), p10)
    return _fma32(ay, np.float32(bottom - top), top)


@njit(inline="always", **_KERNEL)
def _project(px, py, pz, rot, trans, c, fisheye, r_max2, k):
    """(u, v, ok): a LiDAR point through T and the lens; ok = in front (z > 0.2 m) and inside the radius
    where the distortion is valid."""
    x = px * rot[0, 0] + py * rot[0, 1] + pz * rot[0, 2] + trans[0]
    y = px * rot[1, 0] + py * rot[1, 1] + pz * rot[1, 2] + trans[1]
    z = px * rot[2, 0] + py * rot[2, 1] + pz * rot[2, 2] + trans[2]
    if not z > 0.2:
        return -1e6, -1e6, False
    x /= z
    y /= z
    r2 = x * x + y * y
    if not r2 < r_max2:
        return -1e6, -1e6, False
    if fisheye:
        r = math.hypot(x, y)
        if r > 1e-12:
            theta = math.atan(r)
            t2 = theta * theta
            s = theta * (1 + t2 * (c[0] + t2 * (c[1] + t2 * (c[2] + t2 * c[3])))) / max(r, 1e-12)
            x, y = x * s, y * s
        return k[0, 0] * x + k[0, 1] * y + k[0, 2], k[1, 1] * y + k[1, 2], True
    k1, k2, p1, p2, k3, k4, k5, k6 = c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * (r2 * r2 * r2)
    if k4 != 0.0 or k5 != 0.0 or k6 != 0.0:
        radial = radial / (1 + k4 * r2 + k5 * r2 * r2 + k6 * (r2 * r2 * r2))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return k[0, 0] * xd + k[0, 1] * yd + k[0, 2], k[1, 1] * yd + k[1, 2], True


@njit(**_KERNEL)
def sample_view(xyz, silhouette, edge, intensity_edge, visible, rot, trans, c, fisheye, r_max2, k, width, height,
                grey, edges, inside_out, grey_out, offset, sums):
    """One view at one T: per point whether it lands in the image (and is visible), the image's brightness
    there (`inside_out`, `grey_out` at `offset`); into `sums` the edge field summed and counted at the
    depth edges' silhouettes and at the intensity edges: (edge sum, edge count, intensity-edge sum, count)."""
    if fisheye:  # the lens model as a constant in each loop: a flag read per point makes it 3-4x slower
        _sample_loop(xyz, silhouette, edge, intensity_edge, visible, rot, trans, c, True, r_max2, k, width, height,
                     grey, edges, inside_out, grey_out, offset, sums)
    else:
        _sample_loop(xyz, silhouette, edge, intensity_edge, visible, rot, trans, c, False, r_max2, k, width, height,
                     grey, edges, inside_out, grey_out, offset, sums)


@njit(inline="always", **_KERNEL)
def _sample_loop(xyz, silhouette, edge, intensity_edge, visible, rot, trans, c, fisheye, r_max2, k, width, height,
                 grey, edges, inside_out, grey_out, offset, sums):
    w1, h1 = width - 1, height - 1
    for i in range(xyz.shape[0]):
        u, v, ok = _project(xyz[i, 0], xyz[i, 1], xyz[i, 2], rot, trans, c, fisheye, r_max2, k)
        ok = ok and u >= 0 and v >= 0 and u <= w1 and v <= h1 and visible[i]
        inside_out[offset + i] = ok
        if not ok:
            continue
        grey_out[offset + i] = _remap(grey, u, v)
        if intensity_edge[i]:
            sums[2] += _remap(edges, u, v)
            sums[3] += 1.0
        if edge[i]:
            us, vs, oks = _project(silhouette[i, 0], silhouette[i, 1], silhouette[i, 2], rot, trans, c, fisheye,
                                   r_max2, k)
            if oks and us >= 0 and vs >= 0 and us <= w1 and vs <= h1:
                sums[0] += _remap(edges, us, vs)
                sums[1] += 1.0


@njit(**_KERNEL)
def _lerp(a, b, t):
    """NumPy's `_lerp` (quantiles): from b's side for t ≥ 0.5."""
    d = b - a
    return b - d * (1 - t) if t >= 0.5 else a + d * t


@njit(**_KERNEL)
def view_score(intensity, order, inside, grey, centres, qs, bins):
    """(mutual information, points in the image) of the points `inside`: `intensity` quantised into `bins`
    equally filled bins at the quantiles `qs` of the inside points' intensities (read off `order`, the
    points sorted by intensity), the image's brightness soft-binned between the nearest two `centres`: the
    arithmetic of `edges.mutual_information`, point by point in the same order."""
    n = 0
    for i in range(inside.shape[0]):
        n += inside[i]
    if n < bins * 4:
        return 0.0, n
    # the quantiles: NumPy's linear method on the inside points, which `order` visits in sorted order
    nq = qs.shape[0]
    lo = np.empty(nq, np.int64)
    gamma = np.empty(nq)
    for j in range(nq):
        virtual = (n - 1) * qs[j]
        lo[j] = np.int64(math.floor(virtual))
        gamma[j] = virtual - lo[j]
    wanted_lo = np.empty(nq)
    wanted_hi = np.empty(nq)
    rank, j_lo, j_hi = 0, 0, 0
    for s in range(order.shape[0]):
        i = order[s]
        if not inside[i]:
            continue
        value = intensity[i]
        while j_lo < nq and lo[j_lo] == rank:
            wanted_lo[j_lo] = value
            j_lo += 1
        while j_hi < nq and min(lo[j_hi] + 1, n - 1) == rank:
            wanted_hi[j_hi] = value
            j_hi += 1
        rank += 1
        if j_lo == nq and j_hi == nq:
            break
    cut = np.empty(nq)
    for j in range(nq):
        cut[j] = _lerp(wanted_lo[j], wanted_hi[j], gamma[j])
    nc = centres.shape[0]
    hist = np.zeros(bins * bins)
    for i in range(inside.shape[0]):
        if not inside[i]:
            continue
        a = intensity[i]
        ia = 0  # np.searchsorted(cut, a): how many cuts lie below a (counted: no branch to mispredict)
        for j in range(nq):
            ia += cut[j] < a
        b = np.float64(grey[i])
        if b < centres[0]:  # np.interp(b, centres, 0..nc-1), its cases in its order
            pos = 0.0
        elif b > centres[nc - 1]:
            pos = nc - 1.0
        else:
            j = -1  # the last centre at or below b
            for q in range(nc):
                j += centres[q] <= b
            if j == nc - 1 or centres[j] == b:
                pos = np.float64(j)
            else:
                pos = (1.0 / (centres[j + 1] - centres[j])) * (b - centres[j]) + j
        i0 = min(np.int64(math.floor(pos)), nc - 2)
        w = pos - i0
        hist[ia * bins + i0] += 1.0 - w
        hist[ia * bins + i0 + 1] += w
    total = hist.sum()
    pa = np.zeros(bins)
    pb = np.zeros(bins)
    for r in range(bins):
        for q in range(bins):
            h = hist[r * bins + q] / total
            hist[r * bins + q] = h
            pa[r] += h
            pb[q] += h
    mi = 0.0
    for r in range(bins):
        for q in range(bins):
            h = hist[r * bins + q]
            if h > 0:
                mi += h * math.log(h / (pa[r] * pb[q]))
    return mi, n
