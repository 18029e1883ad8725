"""Which motions a scan pins down, read from the point-to-plane ICP problem itself.

A point-to-plane residual n·(R p + t − q) constrains translation along its surface normal n only, so the
translation block of the ICP's normal matrix, Σ n nᵀ over the matched points, says how well each direction
is held: in a corridor the walls, floor and ceiling give normals across it and almost none along it, and
that direction's eigenvalue falls towards zero however many points the scan has. Eigenvalues are taken
per point (the matrix over the point count, so they sum to one), and a direction holding less than
`DEGENERATE_RATIO` of the strongest one's share is one the LiDAR does not measure. Normals come from each
point's neighbours in the scan (PCA); neighbourhoods that are a line rather than a surface (one ring on a
far floor) give no normal and are left out.

Measured on the simulated walk (Puck Hi-Res, 2.4 m corridor): along the corridor 0.25–0.32 of the
walls' share on straight sections, 0.63–0.92 at the crossing; vertical 0.02–0.05 everywhere, since a
±10° sensor 1.05 m up meets the floor only beyond 6 m, at a grazing angle, in rings too far apart to give
normals: the scan alone does not hold its height either. The rotation block (the points' moments p × n)
holds the heading 25–100× better than pitch and roll everywhere: walls far along the corridor give a turn
about the vertical a long lever, while pitch and roll rest on the ±10° band and the far floor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

DEGENERATE_RATIO = 0.45
NEIGHBOURS = 10
MAX_NEIGHBOUR_M = 0.6
MIN_PLANARITY = 0.25  # the middle eigenvalue over the largest: below this the neighbourhood is a line
MAX_POINTS = 4000


@dataclass(frozen=True)
class Constraints:
    """The normal matrix's translation block (eigenvalues as shares of the normals, ascending, and their
    directions as columns, in the scan's frame), its rotation block the same way (turning about each
    axis: the points' moments p × n), and how many points had a normal."""

    shares: np.ndarray  # (3,)
    directions: np.ndarray  # (3, 3), column i goes with shares[i]
    points: int
    rotation_shares: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation_directions: np.ndarray = field(default_factory=lambda: np.eye(3))

    @property
    def degenerate(self) -> np.ndarray:
        """The directions of translation (columns) the scan does not constrain: (3, k), k = 0 when it holds
        every one."""
        return _weak(self.shares, self.directions)

    @property
    def degenerate_rotation(self) -> np.ndarray:
        """The axes of rotation (columns) the scan does not constrain."""
        return _weak(self.rotation_shares, self.rotation_directions)

    def describe(self) -> str:
        weak, turn = self.degenerate, self.degenerate_rotation
        if weak.shape[1] == 0 and turn.shape[1] == 0:
            return "constrained in every direction"
        parts = []
        if weak.shape[1]:
            parts.append("degenerate along " + ", ".join(_axis_name(weak[:, i]) for i in range(weak.shape[1])))
        if turn.shape[1]:
            parts.append("about " + ", ".join(_axis_name(turn[:, i]) for i in range(turn.shape[1])))
        return "; ".join(parts)


def _weak(shares: np.ndarray, directions: np.ndarray) -> np.ndarray:
    return directions[:, shares < DEGENERATE_RATIO * max(float(shares[-1]), 1e-12)]


def _axis_name(d: np.ndarray) -> str:
    i = int(np.argmax(np.abs(d)))
    return f"{'xyz'[i]} ({abs(d[i]):.2f})"


def surface_normals(xyz: np.ndarray, k: int = NEIGHBOURS, max_m: float = MAX_NEIGHBOUR_M,
                    min_planarity: float = MIN_PLANARITY) -> tuple[np.ndarray, np.ndarray]:
    """(normals (M, 3), index into `xyz` of each) for the points whose neighbourhood is a surface: the
    neighbours' covariance and its eigen-decomposition in one numba pass (numpy's batched `eigh` and
    `einsum` cost 6 of a rotation's 8 ms here); `surface_normals_reference` is the numpy form tests compare."""
    p = np.ascontiguousarray(xyz, np.float64)
    if len(p) < k:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    # queried once: a tree built without balancing builds in half the time and answers the same
    _, idx = cKDTree(p, balanced_tree=False, compact_nodes=False).query(p, k=k, distance_upper_bound=max_m)
    normals = np.empty((len(p), 3))
    keep = _planar_normals(p, np.ascontiguousarray(idx, np.int64), min_planarity, normals)
    return normals[keep], np.flatnonzero(keep)


def surface_normals_reference(xyz: np.ndarray, k: int = NEIGHBOURS, max_m: float = MAX_NEIGHBOUR_M,
                              min_planarity: float = MIN_PLANARITY) -> tuple[np.ndarray, np.ndarray]:
    """numpy reference of `surface_normals`."""
    p = np.asarray(xyz, np.float64)
    if len(p) < k:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    dist, idx = cKDTree(p).query(p, k=k, distance_upper_bound=max_m)
    full = np.isfinite(dist).all(1)
    nb = p[idx[full]]  # (M, k, 3)
    centred = nb - nb.mean(1, keepdims=True)
    cov = np.einsum("mki,mkj->mij", centred, centred) / k
    w, v = np.linalg.eigh(cov)  # ascending
    planar = w[:, 1] > min_planarity * np.maximum(w[:, 2], 1e-12)
    return v[planar, :, 0], np.flatnonzero(full)[planar]


@njit(cache=True, nogil=True, inline="always")
def jacobi3(a, v):
    """Diagonalise the symmetric 3×3 `a` in place by cyclic Jacobi rotations (eigenvalues on its diagonal),
    accumulating the rotations into `v` (which starts as the identity: its columns end as eigenvectors)."""
    scale = a[0, 0] + a[1, 1] + a[2, 2]
    for _sweep in range(12):
        off = a[0, 1] * a[0, 1] + a[0, 2] * a[0, 2] + a[1, 2] * a[1, 2]
        if off <= 1e-30 * scale * scale:
            break
        for r, c in ((0, 1), (0, 2), (1, 2)):
            if a[r, c] == 0.0:
                continue
            theta = (a[c, c] - a[r, r]) / (2.0 * a[r, c])
            t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
            cs = 1.0 / math.sqrt(t * t + 1.0)
            sn = t * cs
            for m in range(3):  # a ← a J, then a ← Jᵀ a
                arm, acm = a[m, r], a[m, c]
                a[m, r] = cs * arm - sn * acm
                a[m, c] = sn * arm + cs * acm
            for m in range(3):
                arm, acm = a[r, m], a[c, m]
                a[r, m] = cs * arm - sn * acm
                a[c, m] = sn * arm + cs * acm
            for m in range(3):
                vr, vc = v[m, r], v[m, c]
                v[m, r] = cs * vr - sn * vc
                v[m, c] = sn * vr + cs * vc


@njit(cache=True, nogil=True, inline="always")
def neighbourhood_plane(pts, row, a, v):
    """The plane through the points `row` indexes in `pts` (an index ≥ len(pts) marks no neighbour, as
    cKDTree does): (count, centre x, y, z, lo, mid, hi) with `a` holding the covariance's eigenvalues on its
    diagonal (lo: the least, the plane's normal in column lo of `v`; mid; hi: the largest)."""
    n_pts = pts.shape[0]
    count = 0
    cx = cy = cz = 0.0
    for j in range(row.shape[0]):
        q = row[j]
        if q < n_pts:
            count += 1
            cx += pts[q, 0]
            cy += pts[q, 1]
            cz += pts[q, 2]
    for r in range(3):
        for c in range(3):
            a[r, c] = 0.0
            v[r, c] = 1.0 if r == c else 0.0
    if count == 0:
        return 0, 0.0, 0.0, 0.0, 0, 1, 2
    cx /= count
    cy /= count
    cz /= count
    for j in range(row.shape[0]):
        q = row[j]
        if q >= n_pts:
            continue
        dx, dy, dz = pts[q, 0] - cx, pts[q, 1] - cy, pts[q, 2] - cz
        a[0, 0] += dx * dx
        a[0, 1] += dx * dy
        a[0, 2] += dx * dz
        a[1, 1] += dy * dy
        a[1, 2] += dy * dz
        a[2, 2] += dz * dz
    a[1, 0], a[2, 0], a[2, 1] = a[0, 1], a[0, 2], a[1, 2]
    for r in range(3):
        for c in range(3):
            a[r, c] /= count
    jacobi3(a, v)
    w0, w1, w2 = a[0, 0], a[1, 1], a[2, 2]
    lo = 0 if w0 <= w1 and w0 <= w2 else (1 if w1 <= w2 else 2)
    hi = 0 if w0 > w1 and w0 > w2 else (1 if w1 > w2 else 2)
    if lo == hi:
        hi = (lo + 1) % 3
    return count, cx, cy, cz, lo, 3 - lo - hi, hi


@njit(cache=True, nogil=True)
def _planar_normals(p, idx, min_planarity, normals):
    """Per point with all k neighbours within reach (cKDTree marks a missing one with index len(p)): the
    plane through them (`neighbourhood_plane`), its normal, and whether the middle eigenvalue is above
    `min_planarity` of the largest."""
    n, k = idx.shape
    keep = np.zeros(n, np.bool_)
    a = np.empty((3, 3))
    v = np.empty((3, 3))
    for i in range(n):
        if idx[i, k - 1] >= n:
            continue
        _count, _cx, _cy, _cz, lo, mid, hi = neighbourhood_plane(p, idx[i], a, v)
        if a[mid, mid] > min_planarity * max(a[hi, hi], 1e-12):
            keep[i] = True
            normals[i, 0], normals[i, 1], normals[i, 2] = v[0, lo], v[1, lo], v[2, lo]
    return keep


def scan_constraints(xyz: np.ndarray, rng: np.random.Generator | None = None) -> Constraints:
    """How well the scan's surfaces (points in any frame) hold each direction of translation."""
    p = np.asarray(xyz, np.float64)
    if len(p) > MAX_POINTS:  # a subsample holds the same shares
        rng = rng or np.random.default_rng(0)
        p = p[rng.choice(len(p), MAX_POINTS, replace=False)]
    normals, index = surface_normals(p)
    if len(normals) < 3:
        return Constraints(np.zeros(3), np.eye(3), len(normals))
    w, v = np.linalg.eigh(normals.T @ normals / len(normals))
    moments = np.cross(p[index], normals)  # a turn about ω moves a point by ω × p: along n by ω · (p × n)
    m = moments.T @ moments
    wr, vr = np.linalg.eigh(m / max(float(np.trace(m)), 1e-12))
    return Constraints(np.clip(w, 0.0, 1.0), v, len(normals), np.clip(wr, 0.0, 1.0), vr)
