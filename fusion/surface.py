"""Where on the surface each LiDAR point lies, for sampling its colour.

A return is off the surface by its range noise (σ ≈ 2 cm on a Puck), along the beam; the camera, a few
centimetres away, looks through that point at a different spot of a textured wall than the one nearest
the point. The colour a map point should carry is the surface's nearest it, so each point is moved onto
the line its ring traces through its neighbours (a least-squares line through 2K+1 consecutive returns of
one laser): on a plane that is the foot of the perpendicular within a few millimetres, and the noise
across the surface averages out. Where the neighbours do not lie on a line (an edge, a corner, a thin
object) the point is left where it is.

The moments of each window come from prefix sums along the ring, so the cost does not grow with K.
"""

from __future__ import annotations

import numpy as np
from numba import njit

DEFAULT_HALF_WINDOW = 6
EDGE_STEP_M = 0.15  # a neighbour this much further than the other neighbour's step (× EDGE_RATIO) is an edge
EDGE_RATIO = 3.0
MAX_RESIDUAL_M = 0.04  # RMS distance of the window's points from their line above which nothing moves


def ring_order(ring: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices that list every ring's points in firing order (a stable sort by ring: firing order is
    azimuth order within a rotation), and where each ring starts in that list."""
    order = np.argsort(ring, kind="stable")
    starts = np.searchsorted(ring[order], np.arange(int(ring.max(initial=0)) + 2)).astype(np.int64)
    return order.astype(np.int64), starts


def snap_numpy(xyz: np.ndarray, ring: np.ndarray, half_window: int = DEFAULT_HALF_WINDOW,
               max_residual: float = MAX_RESIDUAL_M) -> np.ndarray:
    """The reference of `_snap_kernel`: points (N, 3) moved onto their ring's local line (float32)."""
    order, starts = ring_order(ring)
    p = np.asarray(xyz, np.float64)[order]
    out = p.copy()
    k = half_window
    for r in range(len(starts) - 1):
        a, b = int(starts[r]), int(starts[r + 1])
        m = b - a
        if m < 2 * k + 1:
            continue
        q = p[a:b]
        s1 = np.vstack([np.zeros((1, 3)), np.cumsum(q, 0)])
        s2 = np.vstack([np.zeros((1, 3, 3)), np.cumsum(q[:, :, None] * q[:, None, :], 0)])
        j = np.arange(k, m - k)
        n = 2 * k + 1
        c = (s1[j + k + 1] - s1[j - k]) / n
        cov = (s2[j + k + 1] - s2[j - k]) / n - c[:, :, None] * c[:, None, :]
        t = (s1[j + k + 1] - s1[j + 1]) / k - (s1[j] - s1[j - k]) / k
        t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
        along = np.einsum("ni,nij,nj->n", t, cov, t)
        residual = np.trace(cov, axis1=1, axis2=2) - along
        ok = residual <= max_residual * max_residual
        foot = c + np.einsum("ni,ni->n", q[j] - c, t)[:, None] * t
        out[a + j[ok]] = foot[ok]
    result = np.empty_like(out)
    result[order] = out
    return result.astype(np.float32)


@njit(cache=True, nogil=True, error_model="numpy")
def _steps_kernel(xyz, order, starts, steps, edge):
    """`range_steps` and `depth_edges` in one pass over the rings."""
    for r in range(starts.shape[0] - 1):
        a, b = starts[r], starts[r + 1]
        prev = -1.0
        for i in range(a, b):
            p = xyz[order[i]]
            rng = np.sqrt(np.float64(p[0]) ** 2 + np.float64(p[1]) ** 2 + np.float64(p[2]) ** 2)
            if i + 1 < b:
                q = xyz[order[i + 1]]
                nxt = abs(np.sqrt(np.float64(q[0]) ** 2 + np.float64(q[1]) ** 2 + np.float64(q[2]) ** 2) - rng)
            else:
                nxt = np.inf
            left = abs(rng - prev) if i > a else np.inf
            best = min(left, nxt)
            steps[order[i]] = best if best < np.inf else 0.0
            worst = max(left if left < np.inf else 0.0, nxt if nxt < np.inf else 0.0)
            edge[order[i]] = worst > EDGE_STEP_M + EDGE_RATIO * (best if best < np.inf else 0.0)
            prev = rng


@njit(cache=True, nogil=True, error_model="numpy")
def _snap_kernel(xyz, order, starts, k, max_residual2, out):
    n_win = 2 * k + 1
    for r in range(starts.shape[0] - 1):
        a, b = starts[r], starts[r + 1]
        m = b - a
        if m < n_win:
            continue
        # prefix sums of the ring's points and their outer products
        s1 = np.zeros((m + 1, 3))
        s2 = np.zeros((m + 1, 6))
        for i in range(m):
            p = xyz[order[a + i]]
            x, y, z = np.float64(p[0]), np.float64(p[1]), np.float64(p[2])
            s1[i + 1, 0] = s1[i, 0] + x
            s1[i + 1, 1] = s1[i, 1] + y
            s1[i + 1, 2] = s1[i, 2] + z
            s2[i + 1, 0] = s2[i, 0] + x * x
            s2[i + 1, 1] = s2[i, 1] + x * y
            s2[i + 1, 2] = s2[i, 2] + x * z
            s2[i + 1, 3] = s2[i, 3] + y * y
            s2[i + 1, 4] = s2[i, 4] + y * z
            s2[i + 1, 5] = s2[i, 5] + z * z
        for j in range(k, m - k):
            hi, lo = j + k + 1, j - k
            cx = (s1[hi, 0] - s1[lo, 0]) / n_win
            cy = (s1[hi, 1] - s1[lo, 1]) / n_win
            cz = (s1[hi, 2] - s1[lo, 2]) / n_win
            xx = (s2[hi, 0] - s2[lo, 0]) / n_win - cx * cx
            xy = (s2[hi, 1] - s2[lo, 1]) / n_win - cx * cy
            xz = (s2[hi, 2] - s2[lo, 2]) / n_win - cx * cz
            yy = (s2[hi, 3] - s2[lo, 3]) / n_win - cy * cy
            yz = (s2[hi, 4] - s2[lo, 4]) / n_win - cy * cz
            zz = (s2[hi, 5] - s2[lo, 5]) / n_win - cz * cz
            tx = (s1[hi, 0] - s1[j + 1, 0]) / k - (s1[j, 0] - s1[lo, 0]) / k
            ty = (s1[hi, 1] - s1[j + 1, 1]) / k - (s1[j, 1] - s1[lo, 1]) / k
            tz = (s1[hi, 2] - s1[j + 1, 2]) / k - (s1[j, 2] - s1[lo, 2]) / k
            norm = max(np.sqrt(tx * tx + ty * ty + tz * tz), 1e-12)
            tx, ty, tz = tx / norm, ty / norm, tz / norm
            along = (tx * (xx * tx + xy * ty + xz * tz) + ty * (xy * tx + yy * ty + yz * tz)
                     + tz * (xz * tx + yz * ty + zz * tz))
            if xx + yy + zz - along > max_residual2:
                continue
            p = xyz[order[a + j]]
            d = (np.float64(p[0]) - cx) * tx + (np.float64(p[1]) - cy) * ty + (np.float64(p[2]) - cz) * tz
            o = order[a + j]
            out[o, 0] = cx + d * tx
            out[o, 1] = cy + d * ty
            out[o, 2] = cz + d * tz


def snap_to_surface(xyz: np.ndarray, ring: np.ndarray, half_window: int = DEFAULT_HALF_WINDOW,
                    max_residual: float = MAX_RESIDUAL_M, backend: str = "numba",
                    order: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Points (N, 3) moved onto their ring's local line where the ring is locally straight (float32)."""
    if backend != "numba":
        return snap_numpy(xyz, ring, half_window, max_residual)
    order_, starts = order if order is not None else ring_order(ring)
    out = np.array(xyz, np.float32, copy=True)
    if len(out):
        _snap_kernel(np.ascontiguousarray(xyz, np.float32), order_, starts, int(half_window),
                     float(max_residual) ** 2, out)
    return out


def range_steps(xyz: np.ndarray, ring: np.ndarray, backend: str = "numba",
                order: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Per point, the smaller range change to its two neighbours along its ring (m): large on a surface the
    beams graze, where a camera sees neighbouring returns of the same wall at quite different depths; small
    beside a depth edge, where one neighbour is on the nearer surface (the smaller step ignores it)."""
    if backend == "numba":
        return ring_steps(xyz, ring, order)[0]
    order, starts = ring_order(ring)
    r = np.linalg.norm(np.asarray(xyz, np.float64)[order], axis=1)
    step = np.abs(np.diff(r))
    left = np.concatenate([[0.0], step])
    right = np.concatenate([step, [0.0]])
    first = starts[:-1][starts[:-1] < len(r)]
    left[first] = np.inf  # no neighbour across the start of a ring
    last = starts[1:][starts[1:] > 0] - 1
    right[last] = np.inf
    both = np.minimum(left, right)
    out = np.empty(len(r), np.float32)
    out[order] = np.where(np.isfinite(both), both, 0.0)
    return out


def _unwrapped_azimuth(azimuth: np.ndarray, order: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Each ring's azimuths (0.01°, in ring order) made increasing across the rotation's wrap through 0°."""
    az = azimuth[order].astype(np.float64)
    out = np.empty_like(az)
    for r in range(len(starts) - 1):
        a, b = int(starts[r]), int(starts[r + 1])
        seg = az[a:b]
        out[a:b] = seg + 36000.0 * np.concatenate([[0], np.cumsum(np.diff(seg) < -18000)])
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _vertical_kernel(xyz, order, starts, az, max_gap, steps):
    n_rings = starts.shape[0] - 1
    for r in range(n_rings):
        a, b = starts[r], starts[r + 1]
        for i in range(a, b):
            p = xyz[order[i]]
            rng = np.sqrt(np.float64(p[0]) ** 2 + np.float64(p[1]) ** 2 + np.float64(p[2]) ** 2)
            best = np.inf
            for q_ring in (r - 1, r + 1):
                if q_ring < 0 or q_ring >= n_rings:
                    continue
                qa, qb = starts[q_ring], starts[q_ring + 1]
                if qb <= qa:
                    continue
                j = np.searchsorted(az[qa:qb], az[i]) + qa
                for k in (j - 1, j):
                    if qa <= k < qb and abs(az[k] - az[i]) <= max_gap:
                        q = xyz[order[k]]
                        d = abs(np.sqrt(np.float64(q[0]) ** 2 + np.float64(q[1]) ** 2 + np.float64(q[2]) ** 2) - rng)
                        best = min(best, d)
            steps[order[i]] = best if best < np.inf else 0.0


def vertical_steps(xyz: np.ndarray, ring: np.ndarray, azimuth: np.ndarray, backend: str = "numba",
                   order: tuple[np.ndarray, np.ndarray] | None = None, max_gap_cdeg: float = 100.0) -> np.ndarray:
    """Per point, the smaller range change to the nearest return (in azimuth) of the ring above and of the ring
    below (m): large on a floor the beams graze, where neighbouring rings land metres apart."""
    order_, starts = order if order is not None else ring_order(ring)
    az = _unwrapped_azimuth(azimuth, order_, starts)
    if backend == "numba":
        steps = np.zeros(len(xyz), np.float32)
        _vertical_kernel(np.ascontiguousarray(xyz, np.float32), order_, starts, az, float(max_gap_cdeg), steps)
        return steps
    p = np.asarray(xyz, np.float64)[order_]
    rng = np.linalg.norm(p, axis=1)
    best = np.full(len(p), np.inf)
    for r in range(len(starts) - 1):
        a, b = int(starts[r]), int(starts[r + 1])
        for q in (r - 1, r + 1):
            if q < 0 or q >= len(starts) - 1 or starts[q + 1] <= starts[q]:
                continue
            qa, qb = int(starts[q]), int(starts[q + 1])
            j = np.searchsorted(az[qa:qb], az[a:b]) + qa
            for k in (j - 1, j):
                ok = (k >= qa) & (k < qb)
                kk = np.where(ok, k, qa)
                ok &= np.abs(az[kk] - az[a:b]) <= max_gap_cdeg
                d = np.where(ok, np.abs(rng[kk] - rng[a:b]), np.inf)
                best[a:b] = np.minimum(best[a:b], d)
    out = np.empty(len(p), np.float32)
    out[order_] = np.where(np.isfinite(best), best, 0.0)
    return out


def ring_steps(xyz: np.ndarray, ring: np.ndarray, order: tuple[np.ndarray, np.ndarray] | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """(`range_steps`, depth edges): a point is at a depth edge (an object's silhouette as the LiDAR sees it)
    when one ring neighbour is much further than the surface's own step to the other."""
    order_, starts_ = order if order is not None else ring_order(ring)
    steps = np.zeros(len(xyz), np.float32)
    edge = np.zeros(len(xyz), np.bool_)
    _steps_kernel(np.ascontiguousarray(xyz, np.float32), order_, starts_, steps, edge)
    return steps, edge


def depth_edges_numpy(xyz: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """The reference of the edge half of `ring_steps`."""
    order, starts = ring_order(ring)
    r = np.linalg.norm(np.asarray(xyz, np.float32).astype(np.float64)[order], axis=1)
    step = np.abs(np.diff(r))
    left = np.concatenate([[np.inf], step])
    right = np.concatenate([step, [np.inf]])
    left[starts[:-1][starts[:-1] < len(r)]] = np.inf
    right[starts[1:][starts[1:] > 0] - 1] = np.inf
    best = np.minimum(left, right)
    worst = np.maximum(np.where(np.isfinite(left), left, 0.0), np.where(np.isfinite(right), right, 0.0))
    edge = worst > EDGE_STEP_M + EDGE_RATIO * np.where(np.isfinite(best), best, 0.0)
    out = np.empty(len(r), bool)
    out[order] = edge
    return out
