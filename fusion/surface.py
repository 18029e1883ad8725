"""The surface around each LiDAR point, from its ring: where to sample its colour, and how deep a camera may
see its own surface run within its footprint.

Snapping. A return is off the surface by its range noise (σ ≈ 2 cm on a Puck), along the beam; the camera,
a few centimetres away, looks through that point at a different spot of a textured wall than the one
nearest the point. The colour a map point should carry is the surface's nearest it, so each point is moved
onto the line its ring traces through its neighbours (a least-squares line through 2K+1 consecutive
returns of one laser): on a plane that is the foot of the perpendicular within a few millimetres, and the
noise across the surface averages out. Where the neighbours do not lie on a line (an edge, a corner, a
thin object) the point is left where it is. The window's moments come from prefix sums along the ring, so
the cost does not grow with K.

Steps. Along its ring, the smaller range change to its two neighbours (large on a wall the beams graze,
small beside an object's silhouette, where one neighbour is on the nearer object); across rings, the
smaller range change to the nearest return of the ring above and below (large on a floor seen at a
grazing angle). A point is at a depth edge when one ring neighbour is much further than the surface's own
step to the other: the LiDAR's view of an object's silhouette.

Everything is two passes over the points in ring order (`_ring_passes`); the numpy functions below are its
reference, piece by piece.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .kernels import FAST_FLAGS
from .parallel import run_all, split_even, workers_for

DEFAULT_HALF_WINDOW = 6
MAX_RESIDUAL_M = 0.04  # RMS distance of the window's points from their line above which nothing moves
EDGE_STEP_M = 0.15  # a neighbour this much further than the other neighbour's step (× EDGE_RATIO) is an edge
EDGE_RATIO = 3.0
ACROSS_GAP_CDEG = 100.0  # a return of the next ring further round than this (0.01°) is no neighbour


@dataclass
class RingGeometry:
    """Per point, in the scan's own order."""

    snapped: np.ndarray  # (N, 3) float32: the point on its ring's local line (or where it was)
    along: np.ndarray  # (N,) float32 m: the smaller range step to its ring neighbours
    across: np.ndarray  # (N,) float32 m: the smaller range step to the rings above and below
    edge: np.ndarray  # (N,) bool: at a depth edge along its ring


def ring_order(ring: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices that list every ring's points in firing order (a stable sort by ring: firing order is
    azimuth order within a rotation), and where each ring starts in that list: a counting sort, the rings
    being a few small numbers (`ring_order_numpy` is its reference)."""
    ring = np.ascontiguousarray(ring)
    n_rings = int(ring.max(initial=0)) + 1
    order, starts = np.empty(len(ring), np.int64), np.empty(n_rings + 1, np.int64)
    _counting_sort(ring, order, starts)
    return order, starts


@njit(cache=True, nogil=True)
def _counting_sort(ring, order, starts):
    starts[:] = 0
    for i in range(ring.shape[0]):
        starts[ring[i] + 1] += 1
    for r in range(1, starts.shape[0]):
        starts[r] += starts[r - 1]
    at = starts[:-1].copy()
    for i in range(ring.shape[0]):
        order[at[ring[i]]] = i
        at[ring[i]] += 1


def ring_order_numpy(ring: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The reference of `ring_order`."""
    order = np.argsort(ring, kind="stable")
    starts = np.searchsorted(ring[order], np.arange(int(ring.max(initial=0)) + 2)).astype(np.int64)
    return order.astype(np.int64), starts


def _unwrapped_azimuth(azimuth: np.ndarray, order: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Each ring's azimuths (0.01°, in ring order) made increasing across the rotation's wrap through 0°."""
    az = (azimuth if order is None else azimuth[order]).astype(np.float64)
    if len(az) == 0:
        return az
    wrap = np.zeros(len(az))
    wrap[1:] = np.diff(az) < -18000
    first = np.minimum(starts[:-1], len(az) - 1)
    wrap[first] = 0  # a ring's start is no wrap
    turns = np.cumsum(wrap)
    ring_of = np.repeat(np.arange(len(starts) - 1), np.diff(starts))
    return az + 36000.0 * (turns - turns[first][ring_of])


def ring_geometry(xyz: np.ndarray, ring: np.ndarray, azimuth: np.ndarray, *, snap: bool = True,
                  half_window: int = DEFAULT_HALF_WINDOW, max_residual: float = MAX_RESIDUAL_M,
                  backend: str = "numba", order: tuple[np.ndarray, np.ndarray] | None = None,
                  sorted_starts: np.ndarray | None = None, workers: int | None = None) -> RingGeometry:
    """Snapped points and steps of a scan (see the module docstring). With `sorted_starts` the points are
    already in ring order (rings starting there) and the result stays in that order. `workers`: threads
    sharing the rings (`parallel.workers_for`: by the scan's size unless given)."""
    n = len(xyz)
    if backend != "numba":
        snapped = snap_numpy(xyz, ring, half_window, max_residual) if snap else np.asarray(xyz, np.float32)
        return RingGeometry(snapped, range_steps_numpy(snapped, ring), vertical_steps_numpy(snapped, ring, azimuth),
                            depth_edges_numpy(snapped, ring))
    if sorted_starts is not None:
        order_, starts = None, sorted_starts
        p = np.ascontiguousarray(xyz, np.float32)
        az = np.ascontiguousarray(azimuth)
    else:
        order_, starts = order if order is not None else ring_order(ring)
        p = np.ascontiguousarray(np.asarray(xyz, np.float32)[order_])
        az = np.ascontiguousarray(azimuth[order_])
    geometry = RingGeometry(p.copy(), np.empty(n, np.float32), np.empty(n, np.float32), np.empty(n, np.bool_))
    if n:
        _ring_passes(p, starts, az, int(half_window), float(max_residual) ** 2, bool(snap), ACROSS_GAP_CDEG,
                     geometry.snapped, geometry.along, geometry.across, geometry.edge, workers_for(n, workers))
    if sorted_starts is not None:
        return geometry
    out = RingGeometry(np.empty_like(p), np.empty(n, np.float32), np.empty(n, np.float32), np.empty(n, np.bool_))
    out.snapped[order_], out.along[order_] = geometry.snapped, geometry.along
    out.across[order_], out.edge[order_] = geometry.across, geometry.edge
    return out


def _ring_passes(p, starts, azimuth, k, max_residual2, snap, max_gap, snapped, along, across, edge, workers=1):
    """All of `ring_geometry` over points already in ring order (`p`, `azimuth` in 0.01°), writing in that
    order: per ring the unwrapped azimuth, the snap, the ranges and the steps along it (`_rings_along`),
    then, once every ring has its ranges, per ring the steps across to the rings either side
    (`_rings_across`). With `workers` > 1 each pass is shared out by rings between threads."""
    n = p.shape[0]
    az, rng = np.empty(n), np.empty(n)
    parts = split_even(np.diff(starts).tolist(), workers) if workers > 1 else [(0, len(starts) - 1)]
    run_all(lambda rr: _rings_along(p, starts, azimuth, k, max_residual2, snap, rr[0], rr[1], az, rng, snapped,
                                    along, edge), parts, workers)
    run_all(lambda rr: _rings_across(starts, max_gap, rr[0], rr[1], az, rng, across), parts, workers)


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FAST_FLAGS)
def _rings_along(p, starts, azimuth, k, max_residual2, snap, r0, r1, az, rng, snapped, along, edge):
    """Rings r0..r1: the unwrapped azimuth (as `_unwrapped_azimuth`: increasing along each ring across the
    wrap), the snap, the ranges, the steps along the ring and the depth edges."""
    n_win = 2 * k + 1
    longest = 0
    for r in range(r0, r1):
        longest = max(longest, starts[r + 1] - starts[r])
    s1 = np.empty((longest + 1, 3))  # the snap's prefix sums, shared by the rings
    s2 = np.empty((longest + 1, 6))
    one = np.uintp(1)  # unsigned indices throughout (see `kernels.py`)
    for r in range(r0, r1):
        a, b = np.uintp(starts[r]), np.uintp(starts[r + 1])
        turns = 0.0
        for i in range(a, b):
            if i > a and float(azimuth[i]) - float(azimuth[i - one]) < -18000.0:
                turns += 36000.0
            az[i] = float(azimuth[i]) + turns
        if snap:
            _snap_ring(p, a, b, np.uintp(k), np.uintp(n_win), max_residual2, snapped, s1, s2)
        for i in range(a, b):
            x, y, z = float(snapped[i, 0]), float(snapped[i, 1]), float(snapped[i, 2])
            rng[i] = math.sqrt(x * x + y * y + z * z)
        for i in range(a, b):
            left = abs(rng[i] - rng[i - one]) if i > a else np.inf
            right = abs(rng[i + one] - rng[i]) if i + one < b else np.inf
            best = min(left, right)
            along[i] = best if best < np.inf else 0.0
            worst = max(left if left < np.inf else 0.0, right if right < np.inf else 0.0)
            edge[i] = worst > EDGE_STEP_M + EDGE_RATIO * (best if best < np.inf else 0.0)


@njit(cache=True, nogil=True, error_model="numpy")
def _rings_across(starts, max_gap, r0, r1, az, rng, across):
    """Rings r0..r1: the smaller range step to the nearest return of the rings below and above (every ring's
    `az` and `rng` written before)."""
    n_rings = starts.shape[0] - 1
    one = np.uintp(1)  # unsigned indices throughout (see `kernels.py`)
    for r in range(r0, r1):
        a, b = np.uintp(starts[r]), np.uintp(starts[r + 1])
        # the rings below and above (an empty or missing one: no candidates); c: the first of that ring past
        # point i's azimuth (its start: none passed yet), so c − 1 is the last at or before it. The two walks
        # are written out: one helper for both, returning (c, best), measured twice as slow here.
        lo_a = np.uintp(starts[r - 1] if r > 0 else 0)
        lo_b = np.uintp(starts[r] if r > 0 else 0)
        hi_a = np.uintp(starts[r + 1] if r + 1 < n_rings else 0)
        hi_b = np.uintp(starts[r + 2] if r + 1 < n_rings else 0)
        c_lo = lo_a
        c_hi = hi_a
        for i in range(a, b):
            ai = az[i]
            best = np.inf
            if lo_b > lo_a:
                while c_lo < lo_b and az[c_lo] <= ai:
                    c_lo += one
                if c_lo > lo_a and ai - az[c_lo - one] <= max_gap:
                    best = min(best, abs(rng[c_lo - one] - rng[i]))
                if c_lo < lo_b and az[c_lo] - ai <= max_gap:
                    best = min(best, abs(rng[c_lo] - rng[i]))
            if hi_b > hi_a:
                while c_hi < hi_b and az[c_hi] <= ai:
                    c_hi += one
                if c_hi > hi_a and ai - az[c_hi - one] <= max_gap:
                    best = min(best, abs(rng[c_hi - one] - rng[i]))
                if c_hi < hi_b and az[c_hi] - ai <= max_gap:
                    best = min(best, abs(rng[c_hi] - rng[i]))
            across[i] = best if best < np.inf else 0.0


@njit(cache=True, nogil=True, error_model="numpy", inline="always", fastmath=FAST_FLAGS)
def _snap_ring(p, a, b, k, n_win, max_residual2, out, s1, s2):
    """One ring's points (a..b) onto their window's line; `s1`, `s2` hold its prefix sums (rows 0..b-a,
    every row after the first written here)."""
    m = b - a  # a, b, k, n_win unsigned (see `kernels.py`)
    if m < n_win:
        return
    one = np.uintp(1)
    s1[0] = 0.0
    s2[0] = 0.0
    for i in range(m):
        x, y, z = float(p[a + i, 0]), float(p[a + i, 1]), float(p[a + i, 2])
        s1[i + one, 0] = s1[i, 0] + x
        s1[i + one, 1] = s1[i, 1] + y
        s1[i + one, 2] = s1[i, 2] + z
        s2[i + one, 0] = s2[i, 0] + x * x
        s2[i + one, 1] = s2[i, 1] + x * y
        s2[i + one, 2] = s2[i, 2] + x * z
        s2[i + one, 3] = s2[i, 3] + y * y
        s2[i + one, 4] = s2[i, 4] + y * z
        s2[i + one, 5] = s2[i, 5] + z * z
    inv_n = 1.0 / float(n_win)
    for j in range(k, m - k):
        hi, lo = j + k + one, j - k
        cx = (s1[hi, 0] - s1[lo, 0]) * inv_n
        cy = (s1[hi, 1] - s1[lo, 1]) * inv_n
        cz = (s1[hi, 2] - s1[lo, 2]) * inv_n
        xx = (s2[hi, 0] - s2[lo, 0]) * inv_n - cx * cx
        xy = (s2[hi, 1] - s2[lo, 1]) * inv_n - cx * cy
        xz = (s2[hi, 2] - s2[lo, 2]) * inv_n - cx * cz
        yy = (s2[hi, 3] - s2[lo, 3]) * inv_n - cy * cy
        yz = (s2[hi, 4] - s2[lo, 4]) * inv_n - cy * cz
        zz = (s2[hi, 5] - s2[lo, 5]) * inv_n - cz * cz
        # the direction from the left half's mean to the right half's (the scale does not matter)
        tx = (s1[hi, 0] - s1[j + one, 0]) - (s1[j, 0] - s1[lo, 0])
        ty = (s1[hi, 1] - s1[j + one, 1]) - (s1[j, 1] - s1[lo, 1])
        tz = (s1[hi, 2] - s1[j + one, 2]) - (s1[j, 2] - s1[lo, 2])
        inv = 1.0 / max(math.sqrt(tx * tx + ty * ty + tz * tz), 1e-12)
        tx, ty, tz = tx * inv, ty * inv, tz * inv
        along = (tx * (xx * tx + xy * ty + xz * tz) + ty * (xy * tx + yy * ty + yz * tz)
                 + tz * (xz * tx + yz * ty + zz * tz))
        if xx + yy + zz - along > max_residual2:
            continue
        d = (float(p[a + j, 0]) - cx) * tx + (float(p[a + j, 1]) - cy) * ty + (float(p[a + j, 2]) - cz) * tz
        out[a + j, 0] = cx + d * tx
        out[a + j, 1] = cy + d * ty
        out[a + j, 2] = cz + d * tz


# --------------------------------------------------------------------------------- numpy references


def snap_numpy(xyz: np.ndarray, ring: np.ndarray, half_window: int = DEFAULT_HALF_WINDOW,
               max_residual: float = MAX_RESIDUAL_M) -> np.ndarray:
    """The snapping half of `_ring_passes`: points (N, 3) moved onto their ring's local line (float32)."""
    order, starts = ring_order(ring)
    p = np.asarray(xyz, np.float32).astype(np.float64)[order]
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
        inv_n = 1.0 / (2 * k + 1)
        c = (s1[j + k + 1] - s1[j - k]) * inv_n
        cov = (s2[j + k + 1] - s2[j - k]) * inv_n - c[:, :, None] * c[:, None, :]
        t = (s1[j + k + 1] - s1[j + 1]) - (s1[j] - s1[j - k])
        t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
        along = np.einsum("ni,nij,nj->n", t, cov, t)
        residual = np.trace(cov, axis1=1, axis2=2) - along
        ok = residual <= max_residual * max_residual
        foot = c + np.einsum("ni,ni->n", q[j] - c, t)[:, None] * t
        out[a + j[ok]] = foot[ok]
    result = np.empty_like(out)
    result[order] = out
    return result.astype(np.float32)


def _ring_ranges(xyz: np.ndarray, ring: np.ndarray):
    order, starts = ring_order(ring)
    r = np.linalg.norm(np.asarray(xyz, np.float32).astype(np.float64)[order], axis=1)
    step = np.abs(np.diff(r))
    left = np.concatenate([[np.inf], step])
    right = np.concatenate([step, [np.inf]])
    left[starts[:-1][starts[:-1] < len(r)]] = np.inf  # no neighbour across the start of a ring
    right[starts[1:][starts[1:] > 0] - 1] = np.inf
    return order, starts, r, left, right


def range_steps_numpy(xyz: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """The along-ring steps of `_ring_passes`."""
    order, _, r, left, right = _ring_ranges(xyz, ring)
    both = np.minimum(left, right)
    out = np.empty(len(r), np.float32)
    out[order] = np.where(np.isfinite(both), both, 0.0)
    return out


def depth_edges_numpy(xyz: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """The depth edges of `_ring_passes`."""
    order, _, r, left, right = _ring_ranges(xyz, ring)
    best = np.minimum(left, right)
    worst = np.maximum(np.where(np.isfinite(left), left, 0.0), np.where(np.isfinite(right), right, 0.0))
    edge = worst > EDGE_STEP_M + EDGE_RATIO * np.where(np.isfinite(best), best, 0.0)
    out = np.empty(len(r), bool)
    out[order] = edge
    return out


def vertical_steps_numpy(xyz: np.ndarray, ring: np.ndarray, azimuth: np.ndarray,
                         max_gap_cdeg: float = ACROSS_GAP_CDEG) -> np.ndarray:
    """The across-ring steps of `_ring_passes`."""
    order, starts, rng, _, _ = _ring_ranges(xyz, ring)
    az = _unwrapped_azimuth(azimuth, order, starts)
    best = np.full(len(rng), np.inf)
    for r in range(len(starts) - 1):
        a, b = int(starts[r]), int(starts[r + 1])
        for q in (r - 1, r + 1):
            if q < 0 or q >= len(starts) - 1 or starts[q + 1] <= starts[q]:
                continue
            qa, qb = int(starts[q]), int(starts[q + 1])
            j = np.searchsorted(az[qa:qb], az[a:b], side="right") + qa  # last at or before, and the next
            for k in (j - 1, j):
                ok = (k >= qa) & (k < qb)
                kk = np.where(ok, k, qa)
                ok &= np.abs(az[kk] - az[a:b]) <= max_gap_cdeg
                d = np.where(ok, np.abs(rng[kk] - rng[a:b]), np.inf)
                best[a:b] = np.minimum(best[a:b], d)
    out = np.empty(len(rng), np.float32)
    out[order] = np.where(np.isfinite(best), best, 0.0)
    return out
