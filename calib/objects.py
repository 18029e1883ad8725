"""Free-standing objects in a still LiDAR's view: the paper's clusters, kept as a check.

The paper removes the ceiling, the floor and the walls and clusters what is left (DBSCAN) into objects; it
scales SfM by the clusters' centroid distances (Eq. 7) and registers cluster to cluster. On a 16-beam LiDAR
an object is a few slices (a 0.5 m box gets 87 points on 2 rings), so its centroid sits where the rings
cut it, not at the object's centre, and Eq. 7's scale is biased; litmap takes the scale from the LiDAR's
surfaces instead (`lidar_ba`). The clusters still say how much of the objects the reconstruction covers:
the share of object points with an SfM point nearby (the paper's "correspondence score", ~84 % there).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .surfaces import Plane

CLUSTER_RADIUS_M = 0.15  # points closer than this join one cluster (DBSCAN's ε)
MIN_CLUSTER_POINTS = 30
WALL_MIN_POINTS = 400  # a vertical plane with this many points is a wall, not an object face
WALL_TOLERANCE_M = 0.06
MAX_OBJECT_RANGE_M = 8.0


@dataclass
class Cluster:
    points: np.ndarray  # (N, 3) LiDAR frame

    @property
    def centroid(self) -> np.ndarray:
        return self.points.mean(0)


def _walls(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Points on large vertical planes: local planes binned by normal direction (2°) and offset (5 cm)."""
    vertical = np.isfinite(normals).all(1) & (np.abs(np.nan_to_num(normals[:, 2], nan=1.0)) < 0.3)
    n = np.nan_to_num(normals)
    az = np.degrees(np.arctan2(n[:, 1], n[:, 0]))
    offset = np.einsum("ij,ij->i", points, n)
    key = np.round(az / 2.0).astype(np.int64) * 100000 + np.round(offset / 0.05).astype(np.int64)
    key = np.where(vertical, key, -1)
    uniq, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    big = (counts >= WALL_MIN_POINTS) & (uniq >= 0)
    return big[inv.reshape(-1)]


def object_clusters(points: np.ndarray, normals: np.ndarray, planes: list[Plane]) -> list[Cluster]:
    """Clusters of the points that are not floor, ceiling or wall, within MAX_OBJECT_RANGE_M."""
    p = np.asarray(points, np.float64)
    keep = np.linalg.norm(p[:, :2], axis=1) < MAX_OBJECT_RANGE_M
    for plane in planes:
        keep &= np.abs(plane.signed(p)) > WALL_TOLERANCE_M
    keep &= ~_walls(p, np.asarray(normals, np.float64))
    q = p[keep]
    if len(q) < MIN_CLUSTER_POINTS:
        return []
    pairs = cKDTree(q).query_pairs(CLUSTER_RADIUS_M, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(q), len(q)))
    n, labels = connected_components(graph, directed=False)
    sizes = np.bincount(labels, minlength=n)
    return [Cluster(q[labels == k]) for k in np.flatnonzero(sizes >= MIN_CLUSTER_POINTS)]


def matched_share(clusters: list[Cluster], sfm_points: np.ndarray, radius_m: float = 0.05) -> float | None:
    """Share of the clusters' points with an SfM point within `radius_m` (None without clusters)."""
    if not clusters or len(sfm_points) == 0:
        return None
    tree = cKDTree(np.asarray(sfm_points, np.float64))
    pts = np.concatenate([c.points for c in clusters])
    d, _i = tree.query(pts, distance_upper_bound=radius_m)
    return float(np.isfinite(d).mean())


def centroid_scale(lidar: list[Cluster], sfm: list[np.ndarray]) -> float | None:
    """The paper's Eq. 7: mean pairwise centroid distance of the LiDAR clusters over that of the matching SfM
    point sets (None with fewer than 3 clusters)."""
    if len(lidar) < 3 or len(sfm) != len(lidar):
        return None
    cl = np.array([c.centroid for c in lidar])
    cs = np.array([s.mean(0) for s in sfm])
    i, j = np.triu_indices(len(cl), 1)
    return float(np.linalg.norm(cl[i] - cl[j], axis=1).mean() / max(np.linalg.norm(cs[i] - cs[j], axis=1).mean(),
                                                                     1e-12))
