"""Surfaces of a spinning LiDAR's scan: normals from the range image, and robust point-to-plane alignment.

A 16-beam LiDAR samples the floor of a corridor as rings 15–40 cm apart, so the nearest neighbours of a
floor point all lie on its own ring (a line) and a normal fitted to them can point anywhere across it:
point-to-plane ICP with such normals (Open3D's, KISS-ICP's point-to-point alike) slides freely in pitch and
height. Measured on the simulated calibration recording: a 4° pitch and 4 cm rise between two holds came out
as 0.03° and 2 mm. Normals here come from the range image instead — the neighbours along the ring and the
point at the same azimuth on the next ring — so the floor's normal points up and pitch is measured.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .camera import rotation

MAX_AZIMUTH_GAP_CDEG = 100  # a neighbour on the next ring further round than 1° is not a neighbour
MAX_STEP_SHARE = 0.08  # a step to a neighbour longer than this share of the range (+5 cm) crosses an edge


def ring_normals(xyz: np.ndarray, ring: np.ndarray, azimuth: np.ndarray) -> np.ndarray:
    """(N, 3) unit normals facing the sensor from each point's neighbours in the range image (NaN where a
    neighbour is missing or across a depth edge)."""
    p = np.asarray(xyz, np.float64)
    ring = np.asarray(ring).astype(np.int64)
    az = np.asarray(azimuth).astype(np.int64)
    out = np.full_like(p, np.nan)
    rng = np.linalg.norm(p, axis=1)
    limit = MAX_STEP_SHARE * rng + 0.05
    by_ring = {r: np.flatnonzero(ring == r) for r in np.unique(ring)}
    by_ring = {r: i[np.argsort(az[i], kind="stable")] for r, i in by_ring.items()}
    for r, idx in by_ring.items():
        if len(idx) < 3:
            continue
        a = az[idx]
        nxt, prv = np.roll(idx, -1), np.roll(idx, 1)
        along = p[nxt] - p[prv]
        ok_along = (np.linalg.norm(p[nxt] - p[idx], axis=1) < limit[idx]) & \
                   (np.linalg.norm(p[prv] - p[idx], axis=1) < limit[idx])
        best = np.full((len(idx), 3), np.nan)
        for r2 in (r + 1, r - 1):
            other = by_ring.get(r2)
            if other is None or len(other) == 0:
                continue
            ao = az[other]
            k = np.clip(np.searchsorted(ao, a), 0, len(other) - 1)
            k0 = np.clip(k - 1, 0, len(other) - 1)
            pick = np.where(np.abs(ao[k] - a) <= np.abs(ao[k0] - a), k, k0)
            across = p[other[pick]] - p[idx]
            ok = ok_along & (np.abs(ao[pick] - a) < MAX_AZIMUTH_GAP_CDEG) & \
                (np.linalg.norm(across, axis=1) < 2.5 * limit[idx])
            n = np.cross(along, across)
            norm = np.linalg.norm(n, axis=1)
            ok &= norm > 1e-12
            n = n / np.where(norm > 0, norm, 1.0)[:, None]
            n[~ok] = np.nan
            best = np.where(np.isnan(best), n, best)
        out[idx] = best
    flip = np.einsum("ij,ij->i", out, p) > 0
    out[flip] *= -1
    return out


BIN_CDEG = 10  # azimuth bins of the averaged range image: 0.1°
WINDOW_BINS = 10  # a plane is fitted over ±1° along its ring and the rings either side
MIN_PLANE_POINTS = 12
MAX_FLATNESS = 0.08  # smallest eigenvalue / middle one: above this the neighbourhood is not a plane


def average_scans(xyz: np.ndarray, ring: np.ndarray, azimuth: np.ndarray, rings: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Points of a still LiDAR's rotations merged into a range image of 0.1° bins: per (ring, bin) the mean of
    the samples within 6 cm of the bin's median range (so a bin on a depth edge keeps one side). The firings
    of successive rotations interleave, so tens of samples fall into each bin and the 2 cm range noise
    averages down. Returns the (rings, bins, 3) grid (NaN where empty) and the sample count per bin."""
    n_bins = 36000 // BIN_CDEG
    key = ring.astype(np.int64) * n_bins + (azimuth.astype(np.int64) // BIN_CDEG) % n_bins
    rng = np.linalg.norm(xyz, axis=1)
    order = np.lexsort((rng, key))
    key_s, rng_s = key[order], rng[order]
    starts = np.flatnonzero(np.r_[True, key_s[1:] != key_s[:-1]])
    counts = np.diff(np.r_[starts, len(key_s)])
    median = rng_s[starts + counts // 2]
    group = np.repeat(np.arange(len(starts)), counts)
    keep = np.abs(rng_s - median[group]) < 0.06
    sums = np.zeros((len(starts), 3))
    np.add.at(sums, group[keep], xyz[order][keep].astype(np.float64))
    n = np.bincount(group[keep], minlength=len(starts))
    grid = np.full((rings * n_bins, 3), np.nan)
    count = np.zeros(rings * n_bins, np.int64)
    ok = n > 0
    grid[key_s[starts[ok]]] = sums[ok] / n[ok, None]
    count[key_s[starts[ok]]] = n[ok]
    return grid.reshape(rings, n_bins, 3), count.reshape(rings, n_bins)


def plane_fits(grid: np.ndarray, window: int = WINDOW_BINS
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Local planes of a range image (rings, bins, 3): for every bin, PCA over the bins within ±`window`
    along its ring and the rings either side (those nearer than 0.1 m + 30 % of the range); a neighbourhood
    that is not flat (an edge, a corner) gives no plane. Returns the planes' centroids, unit normals (facing
    the sensor), a validity mask and each plane's extent (RMS distance of its points from the centroid)."""
    n_rings, n_bins, _ = grid.shape
    centre_r = np.linalg.norm(grid, axis=2)
    s1 = np.zeros((n_rings, n_bins, 3))
    s2 = np.zeros((n_rings, n_bins, 3, 3))
    cnt = np.zeros((n_rings, n_bins))
    rings_used = np.zeros((n_rings, n_bins, 3), bool)
    limit = 0.1 + 0.3 * np.nan_to_num(centre_r, nan=0.0)  # the next ring on a floor 6 m out is 1.4 m away
    for dr in (-1, 0, 1):
        for db in range(-window, window + 1):
            shifted = np.full_like(grid, np.nan)
            lo, hi = max(0, -dr), n_rings - max(0, dr)
            shifted[lo:hi] = np.roll(grid[lo + dr:hi + dr], -db, axis=1)
            gap = np.linalg.norm(shifted - grid, axis=2)
            ok = np.isfinite(gap) & (gap < limit)
            p = np.where(ok[..., None], shifted, 0.0)
            s1 += p
            s2 += p[..., :, None] * p[..., None, :]
            cnt += ok
            rings_used[..., dr + 1] |= ok
    valid = (cnt >= MIN_PLANE_POINTS) & (rings_used.sum(2) >= 2)
    c = np.where(valid[..., None], s1 / np.maximum(cnt, 1)[..., None], np.nan)
    cov = s2 / np.maximum(cnt, 1)[..., None, None] - np.nan_to_num(c)[..., :, None] * np.nan_to_num(c)[..., None, :]
    w, v = np.linalg.eigh(cov.reshape(-1, 3, 3))
    normal = v[:, :, 0].reshape(n_rings, n_bins, 3)
    flat = (w[:, 0] / np.maximum(w[:, 1], 1e-12)).reshape(n_rings, n_bins)
    valid &= flat < MAX_FLATNESS
    facing = np.einsum("ijk,ijk->ij", normal, np.nan_to_num(c)) > 0
    normal = np.where(facing[..., None], -normal, normal)
    radius = np.sqrt(np.maximum(w[:, 1] + w[:, 2], 0)).reshape(n_rings, n_bins)
    return c, normal, valid, radius


@dataclass
class StillView:
    """What a still LiDAR saw over several rotations: the averaged range image's points (every bin that
    holds samples, with its local plane's normal or NaN) and the surface map of its planes."""

    points: np.ndarray  # (M, 3)
    normals: np.ndarray  # (M, 3), NaN where the neighbourhood is not a plane
    surfaces: SurfaceMap


def still_view(xyz: np.ndarray, ring: np.ndarray, azimuth: np.ndarray) -> StillView:
    rings = int(ring.max()) + 1 if len(ring) else 1
    grid, count = average_scans(xyz, ring, azimuth, rings)
    centre, normal, valid, radius = plane_fits(grid)
    has = count > 0
    normals = np.where(valid[..., None], normal, np.nan)
    return StillView(grid[has], normals[has], SurfaceMap.build(centre[valid], normal[valid], radius[valid]))


def still_surfaces(xyz: np.ndarray, ring: np.ndarray, azimuth: np.ndarray) -> SurfaceMap:
    """The surfaces a still LiDAR saw over several rotations: averaged range image, local planes."""
    return still_view(xyz, ring, azimuth).surfaces


@dataclass(frozen=True)
class Plane:
    """An infinite plane n·x = d (n unit, facing the sensor) fitted to many local planes."""

    name: str
    normal: np.ndarray
    d: float
    support: int  # local planes that agree with it

    def signed(self, q: np.ndarray) -> np.ndarray:
        return np.asarray(q, np.float64) @ self.normal - self.d


def floor_and_ceiling(surfaces: SurfaceMap, tolerance_m: float = 0.05, min_support: int = 200) -> list[Plane]:
    """The floor and ceiling as single planes: the local planes facing up (down) below (above) the sensor,
    fitted robustly (PCA over those within `tolerance_m` of the median level, twice). A 16-beam LiDAR sees
    the floor only from 5–6 m out, the cameras mostly near the rig; extending the floor's plane is what
    ties the cameras' height to the LiDAR (everything else it sees near the rig is vertical)."""
    out = []
    up = surfaces.normals[:, 2]
    for name, sel in (("floor", (up > 0.95) & (surfaces.points[:, 2] < 0)),
                      ("ceiling", (up < -0.95) & (surfaces.points[:, 2] > 0))):
        pts = surfaces.points[sel]
        if len(pts) < min_support:
            continue
        n = np.array([0.0, 0.0, 1.0 if name == "floor" else -1.0])
        d = float(np.median(pts @ n))
        for _ in range(3):
            inl = pts[np.abs(pts @ n - d) < tolerance_m]
            if len(inl) < min_support:
                break
            c = inl.mean(0)
            _w, v = np.linalg.eigh(np.cov((inl - c).T))
            n = v[:, 0] * np.sign(v[2, 0] * (1.0 if name == "floor" else -1.0))
            d = float(c @ n)
        inl = int((np.abs(pts @ n - d) < tolerance_m).sum())
        if inl >= min_support:
            out.append(Plane(name, n, d, inl))
    return out


REACH_SHARE = 0.15  # a plane may be matched this share of the query's range away (rings spread with range)


@dataclass
class SurfaceMap:
    """Planes (a point and a normal each, optionally their extent) and a KD-tree of their points: what
    point-to-plane distances are measured against."""

    points: np.ndarray  # (N, 3)
    normals: np.ndarray  # (N, 3) unit
    tree: cKDTree
    radius: np.ndarray | None = None  # (N,) extent of each plane (m), when fitted from a neighbourhood

    @staticmethod
    def build(points: np.ndarray, normals: np.ndarray, radius: np.ndarray | None = None) -> SurfaceMap:
        ok = np.isfinite(normals).all(1) & np.isfinite(points).all(1)
        p, n = np.asarray(points, np.float64)[ok], np.asarray(normals, np.float64)[ok]
        return SurfaceMap(p, n, cKDTree(p), None if radius is None else np.asarray(radius, np.float64)[ok])

    def __len__(self) -> int:
        return len(self.points)

    def distances(self, q: np.ndarray, max_gap: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(signed point-to-plane distance, matched plane, found) of query points. Without extents the
        nearest map point must lie within `max_gap`; with them (planes fitted over several rings) it may lie
        up to REACH_SHARE of the query's range away, as long as the query falls within twice the plane's
        extent and within `max_gap` of the plane itself."""
        q = np.asarray(q, np.float64)
        if self.radius is None:
            d, i = self.tree.query(q, distance_upper_bound=max_gap)
            found = np.isfinite(d)
        else:
            reach = max_gap + REACH_SHARE * np.linalg.norm(q, axis=1)
            d, i = self.tree.query(q, distance_upper_bound=float(reach.max(initial=max_gap)))
            found = np.isfinite(d) & (d < reach)
        i = np.where(found, i, 0)
        offset = q - self.points[i]
        signed = np.einsum("ij,ij->i", offset, self.normals[i])
        if self.radius is not None:
            along = np.linalg.norm(offset - signed[:, None] * self.normals[i], axis=1)
            found &= (along < 2.0 * self.radius[i] + max_gap) & (np.abs(signed) < max_gap)
        return np.where(found, signed, np.nan), i, found


def tukey_weights(r: np.ndarray, c: float) -> np.ndarray:
    """Tukey's biweight: 1 at 0, falling to 0 at |r| = c (outliers count for nothing)."""
    u = np.clip(np.abs(r) / c, 0.0, 1.0)
    return (1 - u * u) ** 2


def small_transform(x: np.ndarray) -> np.ndarray:
    """4×4 from (rotation vector, translation)."""
    t = np.eye(4)
    t[:3, :3] = rotation(x[:3])
    t[:3, 3] = x[3:6]
    return t


def align_point_to_plane(source: np.ndarray, target: SurfaceMap, initial: np.ndarray,
                         gaps: tuple[float, ...] = (0.5, 0.3, 0.15, 0.08), iterations: int = 30,
                         with_scale: bool = False) -> tuple[np.ndarray, float, float]:
    """Transform (4×4; a similarity when `with_scale`: its 3×3 is s·R) taking `source` points onto the
    target's surfaces, from `initial`, by Gauss-Newton with Tukey weights over shrinking match gaps.
    Returns (transform, scale, share of source points matched within the last gap)."""
    t = np.asarray(initial, np.float64).copy()
    scale = float(np.cbrt(np.linalg.det(t[:3, :3]))) if with_scale else 1.0
    r = t[:3, :3] / scale
    trans = t[:3, 3].copy()
    src = np.asarray(source, np.float64)
    share = 0.0
    for gap in gaps:
        for _ in range(iterations):
            q = (scale * src) @ r.T + trans
            d, i, ok = target.distances(q, gap)
            if ok.sum() < 10:
                break
            q, n, res = q[ok], target.normals[i[ok]], d[ok]
            w = tukey_weights(res, gap)
            cols = [np.cross(q, n), n]
            if with_scale:
                cols.append(np.einsum("ij,ij->i", q - trans, n)[:, None])
            jac = np.hstack(cols)
            h = (jac * w[:, None]).T @ jac
            g = (jac * w[:, None]).T @ res
            x = -np.linalg.solve(h + 1e-9 * np.eye(len(g)), g)
            dr = rotation(x[:3])
            r, trans = dr @ r, dr @ trans + x[3:6]
            if with_scale:  # q' = dR ((1 + ds) s R p + t) + dt
                scale *= 1 + x[6]
            if np.linalg.norm(x[:3]) < 1e-7 and np.linalg.norm(x[3:6]) < 1e-6:
                break
        share = float(ok.mean()) if len(ok) else 0.0
    out = np.eye(4)
    out[:3, :3] = scale * r
    out[:3, 3] = trans
    return out, scale, share


def anchor(points: np.ndarray, surfaces: SurfaceMap | None, planes: list[Plane], gap: float,
           fov_deg: tuple[float, float] = (-10.5, 10.5)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(point index, plane point, plane normal) of the points (LiDAR frame) that lie on a LiDAR surface:
    inside the LiDAR's vertical field of view its local planes, outside it the floor and ceiling planes
    extended (within `gap` of them either way)."""
    pts = np.asarray(points, np.float64)
    lo, hi = np.radians(fov_deg[0]), np.radians(fov_deg[1])
    elev = np.arctan2(pts[:, 2], np.hypot(pts[:, 0], pts[:, 1]))
    band = (elev > lo) & (elev < hi)
    idx, at, nrm = [np.zeros(0, np.int64)], [np.zeros((0, 3))], [np.zeros((0, 3))]
    if surfaces is not None and len(surfaces):
        cand = np.flatnonzero(band)
        _dist, i, found = surfaces.distances(pts[cand], gap)
        idx.append(cand[found])
        at.append(surfaces.points[i[found]])
        nrm.append(surfaces.normals[i[found]])
    for plane in planes:
        cand = np.flatnonzero(~band)
        dist = plane.signed(pts[cand])
        ok = np.abs(dist) < gap
        idx.append(cand[ok])
        at.append(pts[cand[ok]] - dist[ok, None] * plane.normal)
        nrm.append(np.tile(plane.normal, (int(ok.sum()), 1)))
    return np.concatenate(idx), np.concatenate(at), np.concatenate(nrm)


def align_similarity(points: np.ndarray, surfaces: SurfaceMap, planes: list[Plane], initial: np.ndarray,
                     gaps: tuple[float, ...] = (0.3, 0.15, 0.08, 0.04), iterations: int = 20,
                     fov_deg: tuple[float, float] = (-10.5, 10.5)) -> tuple[np.ndarray, float, int]:
    """Similarity (4×4, s·R | t) taking `points` onto the LiDAR's surfaces (`anchor`), from `initial`, by
    Gauss–Newton with Tukey weights over shrinking gaps. Returns (transform, scale, points anchored)."""
    t = np.asarray(initial, np.float64).copy()
    scale = float(np.cbrt(np.linalg.det(t[:3, :3])))
    r, trans = t[:3, :3] / scale, t[:3, 3].copy()
    src = np.asarray(points, np.float64)
    n_anchor = 0
    for gap in gaps:
        for _ in range(iterations):
            q = (scale * src) @ r.T + trans
            idx, at, nrm = anchor(q, surfaces, planes, gap, fov_deg)
            n_anchor = len(idx)
            if n_anchor < 10:
                break
            qa = q[idx]
            res = np.einsum("ij,ij->i", qa - at, nrm)
            w = tukey_weights(res, gap)
            jac = np.hstack([np.cross(qa, nrm), nrm, np.einsum("ij,ij->i", qa - trans, nrm)[:, None]])
            h = (jac * w[:, None]).T @ jac
            g = (jac * w[:, None]).T @ res
            x = -np.linalg.solve(h + 1e-9 * np.eye(7), g)
            dr = rotation(x[:3])
            r, trans, scale = dr @ r, dr @ trans + x[3:6], scale * (1 + x[6])
            if np.linalg.norm(x[:3]) < 1e-7 and np.linalg.norm(x[3:6]) < 1e-6 and abs(x[6]) < 1e-7:
                break
    out = np.eye(4)
    out[:3, :3] = scale * r
    out[:3, 3] = trans
    return out, scale, n_anchor
