"""A person walking through the `walk` scenario (field profile): capsules intersected analytically.

The scene's mesh is static, so the person is not in it: rays are intersected with seven capsules (legs,
arms, torso, neck, helmeted head) posed at each ray's own time (each LiDAR firing, each camera frame's
middle), and the nearer of person and scene wins. They walk towards the trolley along the west corridor,
pass it on its left, and stop near the corridor's end; legs and arms swing with the stride. They wear dark
trousers and a hi-vis vest whose two retro-reflective bands return LiDAR intensities above 100, as real
ones do. They cast no shadows. `true_colour` covers the static scene only: points on the person (within
`Person.distance` of them at a point's time) are to be left out of colour scores.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PERSON_ID = 100  # object id in id buffers
# part: start (x, y, z), end, radius; x forward, y left, z up, in the person's frame, standing still
_PARTS = (
    ("leg_l", (0.0, 0.1, 0.9), (0.0, 0.1, 0.09), 0.075),
    ("leg_r", (0.0, -0.1, 0.9), (0.0, -0.1, 0.09), 0.075),
    ("torso", (0.0, 0.0, 0.98), (0.0, 0.0, 1.38), 0.18),
    ("arm_l", (0.0, 0.24, 1.42), (0.0, 0.26, 0.86), 0.05),
    ("arm_r", (0.0, -0.24, 1.42), (0.0, -0.26, 0.86), 0.05),
    ("neck", (0.0, 0.0, 1.45), (0.0, 0.0, 1.52), 0.06),
    ("head", (0.0, 0.0, 1.64), (0.0, 0.0, 1.65), 0.12),
)
_ALBEDO = {"leg": (0.05, 0.06, 0.12), "torso": (0.85, 0.32, 0.02), "arm": (0.80, 0.30, 0.03),
           "neck": (0.45, 0.30, 0.24), "head": (0.85, 0.82, 0.70), "band": (0.80, 0.80, 0.76)}
_REFLECTIVITY = {"leg": 18.0, "torso": 55.0, "arm": 50.0, "neck": 30.0, "head": 70.0, "band": 220.0}
BANDS_Z = ((1.04, 1.10), (1.24, 1.30))  # the vest's retro-reflective bands (height above the floor, m)


@dataclass(frozen=True)
class Person:
    """Walks from `start` (x, y) along -x at `speed` m/s from `t0`, stopping at `stop_x`."""

    start: tuple[float, float] = (9.0, 0.62)
    speed: float = 1.25
    t0: float = 0.0
    stop_x: float = -15.2
    stride_m: float = 1.4
    swing_deg: float = 24.0
    kernel: bool = True  # intersect with person_kernels.capsules_hit (False: the numpy reference, _capsule)

    def position(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, walked distance) at times t (s since the recording start)."""
        t = np.asarray(t, np.float64)
        walked = np.clip((t - self.t0) * self.speed, 0.0, self.start[0] - self.stop_x)
        return self.start[0] - walked, np.full(t.shape, self.start[1]), walked

    def capsules(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World (..., 7, 3) starts, ends and (7,) radii of the parts at times t."""
        t = np.atleast_1d(np.asarray(t, np.float64))
        x, y, walked = self.position(t)
        moving = (walked > 0) & (walked < self.start[0] - self.stop_x)
        swing = np.deg2rad(self.swing_deg) * np.sin(2 * np.pi * walked / self.stride_m) * moving
        heading = np.pi  # walking along -x
        ch, sh = np.cos(heading), np.sin(heading)
        a = np.array([p[1] for p in _PARTS])
        b = np.array([p[2] for p in _PARTS])
        r = np.array([p[3] for p in _PARTS])
        starts = np.broadcast_to(a, t.shape + a.shape).copy()
        ends = np.broadcast_to(b, t.shape + b.shape).copy()
        for k, sign, length in ((0, 1, 0.81), (1, -1, 0.81), (3, -1, 0.56), (4, 1, 0.56)):
            ang = sign * swing
            ends[..., k, 0] = starts[..., k, 0] + length * np.sin(ang)
            ends[..., k, 2] = starts[..., k, 2] - length * np.cos(ang)
        out = []
        for pts in (starts, ends):
            wx = ch * pts[..., 0] - sh * pts[..., 1] + x[..., None]
            wy = sh * pts[..., 0] + ch * pts[..., 1] + y[..., None]
            out.append(np.stack([wx, wy, pts[..., 2]], -1))
        return out[0], out[1], r

    def bounds_hit(self, origin: np.ndarray, dirs: np.ndarray, t: float) -> np.ndarray:
        """Whether rays from one origin meet the capsule (radius 0.6 m, 0-1.9 m high) around the person at t."""
        x, y, _ = self.position(np.array([t]))
        n = len(dirs)
        a = np.broadcast_to(np.array([x[0], y[0], 0.0]), (n, 3))
        b = np.broadcast_to(np.array([x[0], y[0], 1.9]), (n, 3))
        hit, _ = _capsule(np.broadcast_to(np.asarray(origin, np.float64), (n, 3)), np.asarray(dirs, np.float64),
                          a, b, 0.6)
        return np.isfinite(hit)

    def intersect(self, origins: np.ndarray, dirs: np.ndarray, t: np.ndarray | float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ray distance (inf = miss), unit normal and part index of rays (N, 3) at times t (N,) or scalar."""
        n = len(dirs)
        o = np.broadcast_to(np.asarray(origins, np.float64), (n, 3))
        d = np.asarray(dirs, np.float64)
        tt = np.broadcast_to(np.asarray(t, np.float64), (n,))
        best = np.full(n, np.inf)
        part = np.full(n, -1, np.int64)
        normal = np.zeros((n, 3))
        if n == 0:
            return best, normal, part
        x, y, _ = self.position(tt)
        rel = o[:, :2] - np.stack([x, y], 1)
        dxy = d[:, :2]
        along = -np.einsum("ij,ij->i", rel, dxy) / np.maximum(np.einsum("ij,ij->i", dxy, dxy), 1e-12)
        closest = rel + np.maximum(along, 0)[:, None] * dxy
        near = np.flatnonzero(np.hypot(closest[:, 0], closest[:, 1]) < 0.75)
        if len(near) == 0:
            return best, normal, part
        if np.ndim(t) == 0:  # one time for all rays (a camera frame): pose the body once
            sa, sb, radius = (np.broadcast_to(a, (len(near),) + a.shape[1:]) if a.ndim > 1 else a
                              for a in self.capsules(np.array([float(t)])))
        else:
            sa, sb, radius = self.capsules(tt[near])  # (M, 7, 3)
        on, dn = o[near], d[near]
        if self.kernel:
            from .person_kernels import capsules_hit

            best[near], part[near], normal[near] = capsules_hit(on, dn, sa, sb, np.asarray(radius, np.float64))
            return best, normal, part
        for k in range(len(radius)):
            hit_t, hit_n = _capsule(on, dn, sa[:, k], sb[:, k], radius[k])
            better = hit_t < best[near]
            idx = near[better]
            best[idx], normal[idx], part[idx] = hit_t[better], hit_n[better], k
        return best, normal, part

    def appearance(self, points: np.ndarray, part: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Albedo (N, 3) and LiDAR reflectivity (N,) of hit points on parts."""
        names = list(_ALBEDO)
        kind = np.array([names.index(p[0].split("_")[0]) for p in _PARTS])[np.maximum(part, 0)]
        band = np.zeros(len(part), bool)
        for z0, z1 in BANDS_Z:
            band |= (points[:, 2] > z0) & (points[:, 2] < z1)
        band &= (kind == names.index("torso")) | (kind == names.index("arm"))
        kind = np.where(band, names.index("band"), kind)
        albedo = np.array([_ALBEDO[k] for k in names], np.float32)[kind]
        refl = np.array([_REFLECTIVITY[k] for k in names], np.float32)[kind]
        return albedo, refl

    def distance(self, points: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Distance (N,) from world points to the person's surface at times t (negative inside)."""
        sa, sb, radius = self.capsules(np.asarray(t, np.float64).reshape(-1))
        p = np.asarray(points, np.float64)[:, None, :]
        ba = sb - sa
        h = np.clip(np.einsum("nkj,nkj->nk", p - sa, ba) / np.maximum(np.einsum("nkj,nkj->nk", ba, ba), 1e-12),
                    0, 1)
        return (np.linalg.norm(p - sa - h[..., None] * ba, axis=-1) - radius).min(1)

    def describe(self) -> dict:
        return {"start_xy": list(self.start), "speed_mps": self.speed, "t0_s": self.t0, "stop_x": self.stop_x,
                "stride_m": self.stride_m, "swing_deg": self.swing_deg, "object_id": PERSON_ID,
                "parts": [{"name": p[0], "start": list(p[1]), "end": list(p[2]), "radius": p[3]} for p in _PARTS],
                "rebuild": "recorder.sim.person.Person(start, speed, t0, stop_x, stride_m, swing_deg)",
                "note": "not in the static mesh nor in true_colour; it casts no shadows"}


def _capsule(o: np.ndarray, d: np.ndarray, a: np.ndarray, b: np.ndarray, r: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """Nearest intersection t (inf = none, only t > 0) and unit normal of rays with capsules a-b of radius r."""
    ba, oa = b - a, o - a
    baba = np.einsum("ij,ij->i", ba, ba)
    bard = np.einsum("ij,ij->i", ba, d)
    baoa = np.einsum("ij,ij->i", ba, oa)
    rdoa = np.einsum("ij,ij->i", d, oa)
    oaoa = np.einsum("ij,ij->i", oa, oa)
    qa = baba - bard * bard
    qb = baba * rdoa - baoa * bard
    qc = baba * oaoa - baoa * baoa - r * r * baba
    h = qb * qb - qa * qc
    t = np.full(len(o), np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        tb = (-qb - np.sqrt(np.maximum(h, 0))) / qa
        yb = baoa + tb * bard
        body = (h >= 0) & (qa > 1e-12) & (yb > 0) & (yb < baba) & (tb > 0)
        t = np.where(body, tb, t)
        # the end caps (spheres) where the body was not hit
        oc = np.where((yb <= 0)[:, None] | (qa <= 1e-12)[:, None], oa, o - b)
        cb = np.einsum("ij,ij->i", d, oc)
        cc = np.einsum("ij,ij->i", oc, oc) - r * r
        hc = cb * cb - cc
        tc = -cb - np.sqrt(np.maximum(hc, 0))
        cap = ~body & (h >= 0) & (hc > 0) & (tc > 0)
        t = np.where(cap, tc, t)
    p = o + np.where(np.isfinite(t), t, 0)[:, None] * d
    s = np.clip(np.einsum("ij,ij->i", p - a, ba) / np.maximum(baba, 1e-12), 0, 1)
    n = p - (a + s[:, None] * ba)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return t, n
