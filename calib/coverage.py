"""Coverage analysis (DESIGN.md §4, the paper's Eq. 1): where the rig's cameras see all 360°.

The cameras sit a few centimetres off the LiDAR's axis, each with its own horizontal field of view, so
between two neighbours there is a wedge near the rig that neither sees. Their inner FOV boundaries (the
left edge of one, the right edge of the next) meet at a radius R; beyond the largest R over all
neighbouring pairs every azimuth is in some camera's view. Computed in the horizontal plane from each
camera's position, facing and horizontal FOV through its lens model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .camera import field_of_view_deg
from .rig import CameraConfig, Rig


@dataclass(frozen=True)
class PairCoverage:
    left: str  # the camera whose left FOV edge bounds the gap
    right: str  # its neighbour counter-clockwise, whose right edge bounds it
    radius_m: float  # where the two edges meet (inf: they never do, a permanent blind wedge)
    gap_deg: float  # angle between the facings minus the two half-FOVs (< 0: the views overlap)


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def edges_meet(p1: np.ndarray, u1: np.ndarray, p2: np.ndarray, u2: np.ndarray) -> float:
    """Eq. 1: R = |p1 + ((p2 − p1) × u2) / (u1 × u2) · u1|, the distance from the LiDAR axis where the ray
    p1 + s·u1 meets the ray p2 + t·u2 (inf when they meet behind the cameras or never)."""
    denom = _cross(u1, u2)
    if abs(denom) < 1e-12:
        return math.inf
    s = _cross(p2 - p1, u2) / denom
    t = _cross(p2 - p1, u1) / denom
    if s < 0 or t < 0:
        return math.inf
    return float(np.linalg.norm(p1 + s * u1))


def camera_geometry(cam: CameraConfig) -> tuple[np.ndarray, float, float]:
    """(position x, y in the LiDAR frame, facing as yaw CCW from x, half the horizontal FOV), radians."""
    pose = cam.T_lidar_cam
    fwd = pose[:3, 2]
    yaw = math.atan2(fwd[1], fwd[0])  # counter-clockwise from x, in the LiDAR frame
    half = math.radians(field_of_view_deg(cam.K, cam.D, cam.width, cam.height, cam.model)[0]) / 2
    return pose[:2, 3].copy(), yaw, half


MAX_TILT_DEG = 45.0  # a camera looking further up or down than this has no horizontal facing for Eq. 1


def tilt_deg(cam: CameraConfig) -> float:
    """How far the camera's optical axis points above (+) or below (−) the LiDAR's horizontal plane."""
    return math.degrees(math.asin(float(np.clip(cam.T_lidar_cam[2, 2], -1.0, 1.0))))  # the axis is a unit vector


def sideways_cameras(rig: Rig) -> list[CameraConfig]:
    """The calibrated cameras Eq. 1 applies to: those looking within `MAX_TILT_DEG` of the horizontal plane
    (one looking up has no facing in it: its yaw would be noise, and it would be counted as covering an
    azimuth it does not see)."""
    return [c for c in rig.cameras if c.calibrated and abs(tilt_deg(c)) <= MAX_TILT_DEG]


def pair_coverage(rig: Rig) -> list[PairCoverage]:
    """Every pair of neighbouring sideways cameras (by facing, counter-clockwise) and where their views
    join."""
    cams = sideways_cameras(rig)
    geo = sorted(((camera_geometry(c), c.name) for c in cams), key=lambda g: g[0][1])
    out = []
    for i, ((p1, yaw1, half1), name1) in enumerate(geo):
        (p2, yaw2, half2), name2 = geo[(i + 1) % len(geo)]
        alpha = (yaw2 - yaw1) % (2 * math.pi) or 2 * math.pi
        u1 = np.array([math.cos(yaw1 + half1), math.sin(yaw1 + half1)])
        u2 = np.array([math.cos(yaw2 - half2), math.sin(yaw2 - half2)])
        gap = math.degrees(alpha - half1 - half2)
        radius = edges_meet(p1, u1, p2, u2) if gap < 0 else math.inf
        out.append(PairCoverage(name1, name2, radius, gap))
    return out


def blind_radius(rig: Rig) -> float:
    """The radius beyond which the rig's cameras see every azimuth (inf when some pair leaves a gap)."""
    pairs = pair_coverage(rig)
    return max((p.radius_m for p in pairs), default=math.inf)
