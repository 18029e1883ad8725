"""Lamps for the field profile: ceiling fixtures and the trolley's headlamp, with falloff and shadows.

Units: illuminance is relative to the reference illuminance, the fixtures' mean illuminance on the floor
within 5 m of the crossing's centre (what a lighting survey reports for an area; no shadows counted),
so `--lux` scales the whole light and 0.5 lx looks like 480 lx, only darker. A surface of albedo a under
irradiance E (RGB, relative) renders as a · E, i.e. what the ideal profile renders (a · 1) under uniform
light of the reference illuminance; the scene's `true_colour` stays the albedo (what fusion is scored
against), and `irradiance` here says how far each point's light is from that.

- Fixtures are tube lamps under the ceiling, Lambertian downwards (I = I0 cos θ from the nadir), each with
  its own colour temperature; each is sampled at a few points along the tube, so the objects' shadows have
  penumbras. Their light is baked once per scene into the mesh's vertices (shadow rays included) and read
  back by barycentric interpolation; the mesh is a 10 cm grid in the field profile, the bake's resolution.
- The headlamp moves with the rig, so it is evaluated per frame at the surface points a camera sees,
  with a shadow ray each (hard shadows): inverse-square falloff, cosine shading, a spot-cone profile.
- A little ambient light stands for bounce light, so shadows are dark but not black.
- Mains flicker: fixtures (not the LED headlamp) are modulated at twice the mains frequency; a frame's
  rows integrate that over their own exposure window (rolling shutter), so it beats with the exposure.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from calib.camera import LUMA

if TYPE_CHECKING:
    from .scene import Scene

_XYZ_TO_SRGB = np.array([[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]])
REFERENCE_RADIUS_M = 5.0  # the reference illuminance: the mean over the floor this close to the crossing's centre
SHADOW_BIAS_M = 0.01
HEADLAMP_MOUNT = (0.05, 0.0, 0.32)  # on the trolley's mast, above the LiDAR (LiDAR frame, m)
HEADLAMP_PITCH_DEG = 12.0  # aimed forward (+x of the LiDAR), a little down
HEADLAMP_CONE_DEG = (18.0, 38.0, 70.0)  # full beam inside, falling to spill at, spill ends at
HEADLAMP_SPILL = 0.05
HEADLAMP_CCT_K = 5700.0
# Ceiling fixtures: position along the floor (x, y), tube axis, tube length, colour temperature, output.
FIXTURES = (
    (0.35, -0.45, "x", 0.9, 4000.0, 1.0),
    (7.2, 0.0, "x", 1.2, 5000.0, 1.3),
    (-7.8, 0.0, "x", 1.2, 3000.0, 1.2),
    (0.0, 8.2, "y", 1.2, 2200.0, 1.4),
    (0.0, -6.2, "y", 1.2, 6500.0, 1.1),
    (14.8, 0.0, "x", 0.6, 4000.0, 0.7),
)
FIXTURE_DROP_M = 0.08  # diffuser centre below the ceiling
DIFFUSER_M = (0.07, 0.05)  # width, height of a tube's diffuser


def cct_rgb(cct_k: float) -> np.ndarray:
    """Linear sRGB (luminance 1) of a blackbody-like lamp of colour temperature `cct_k` (Kang et al. 2002)."""
    t = float(np.clip(cct_k, 1667.0, 25000.0))
    if t <= 4000:
        x = -0.2661239e9 / t ** 3 - 0.2343589e6 / t ** 2 + 0.8776956e3 / t + 0.179910
    else:
        x = -3.0258469e9 / t ** 3 + 2.1070379e6 / t ** 2 + 0.2226347e3 / t + 0.240390
    if t <= 2222:
        y = -1.1063814 * x ** 3 - 1.34811020 * x ** 2 + 2.18555832 * x - 0.20219683
    elif t <= 4000:
        y = -0.9549476 * x ** 3 - 1.37418593 * x ** 2 + 2.09137015 * x - 0.16748867
    else:
        y = 3.0817580 * x ** 3 - 5.87338670 * x ** 2 + 3.75112997 * x - 0.37001483
    rgb = np.maximum(_XYZ_TO_SRGB @ np.array([x / y, 1.0, (1 - x - y) / y]), 0.0)
    return rgb / float(LUMA @ rgb)


@dataclass(frozen=True)
class Lamp:
    """One lamp. Fixtures: `position` (tube centre) and `axis` (along the tube) in the world frame,
    Lambertian downwards. The headlamp: `position` and `axis` (beam direction) in the LiDAR frame.
    `intensity` is the luminous intensity on its axis, in reference illuminance × m² (so the illuminance
    it gives 1 m away, facing it)."""

    name: str
    kind: str  # "fixture" or "headlamp"
    position: tuple[float, float, float]
    axis: tuple[float, float, float]
    length_m: float
    cct_k: float
    intensity: float

    @property
    def rgb(self) -> np.ndarray:
        return cct_rgb(self.cct_k)

    def samples(self, n: int) -> np.ndarray:
        """(n, 3) points along the tube (one point for the headlamp)."""
        if self.kind != "fixture" or n <= 1:
            return np.asarray(self.position, np.float64)[None]
        s = (np.arange(n) + 0.5) / n - 0.5
        return np.asarray(self.position) + s[:, None] * self.length_m * np.asarray(self.axis)


def smoothstep(edge0: float, edge1: float, x: np.ndarray) -> np.ndarray:
    u = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return u * u * (3 - 2 * u)


def headlamp_profile(cos_angle: np.ndarray) -> np.ndarray:
    """Relative intensity of the headlamp at an angle off its axis (cosine given): beam, then spill."""
    a = np.degrees(np.arccos(np.clip(cos_angle, -1.0, 1.0)))
    inner, edge, spill = HEADLAMP_CONE_DEG
    return smoothstep(edge, inner, a) * (1 - HEADLAMP_SPILL) + HEADLAMP_SPILL * smoothstep(spill, edge, a)


def flicker_rows(t_rows: np.ndarray, exposure_s: float, mains_hz: float, depth: float, phase: float
                 ) -> np.ndarray:
    """Mean fixture output (1 = steady) over each row's exposure window centred at `t_rows`."""
    if mains_hz <= 0 or depth <= 0:
        return np.ones(np.shape(t_rows), np.float32)
    w = 2 * np.pi * 2 * mains_hz
    x = w * max(exposure_s, 1e-7) / 2
    return (1 + depth * np.cos(w * np.asarray(t_rows) + phase) * np.sin(x) / x).astype(np.float32)


@dataclass
class Lighting:
    """The scene's lamps and what they do to surfaces (see the module docstring)."""

    lamps: tuple[Lamp, ...]
    ambient: float
    mains_hz: float
    flicker_depth: float
    flicker_phase: float
    shadow_samples: int
    _vertex: np.ndarray | None = field(default=None, repr=False)

    @property
    def fixtures(self) -> tuple[Lamp, ...]:
        return tuple(lamp for lamp in self.lamps if lamp.kind == "fixture")

    @property
    def headlamp(self) -> Lamp | None:
        return next((lamp for lamp in self.lamps if lamp.kind == "headlamp"), None)

    def ambient_rgb(self) -> np.ndarray:
        cols = [lamp.rgb for lamp in self.fixtures] or [np.ones(3)]
        return self.ambient * np.mean(cols, axis=0)

    # ------------------------------------------------------------------ fixtures
    def _fixture_samples(self) -> tuple[np.ndarray, np.ndarray]:
        """Sample points (M, 3) and their RGB intensity (M, 3)."""
        pts, rgb = [], []
        for lamp in self.fixtures:
            s = lamp.samples(self.shadow_samples)
            pts.append(s)
            rgb.append(np.repeat((lamp.intensity / len(s) * lamp.rgb)[None], len(s), 0))
        if not pts:
            return np.zeros((0, 3)), np.zeros((0, 3))
        return np.concatenate(pts), np.concatenate(rgb)

    def fixture_irradiance(self, scene: Scene | None, points: np.ndarray, normals: np.ndarray,
                           chunk: int = 200_000) -> np.ndarray:
        """(N, 3) illuminance from the fixtures at points with unit normals; shadow rays when `scene`."""
        samples, rgb = self._fixture_samples()
        out = np.zeros((len(points), 3), np.float64)
        for a in range(0, len(points), chunk):
            p, n = points[a:a + chunk].astype(np.float64), normals[a:a + chunk].astype(np.float64)
            for s, c in zip(samples, rgb):
                d = s - p
                r2 = np.einsum("ij,ij->i", d, d)
                r = np.sqrt(r2)
                cos_r = np.einsum("ij,ij->i", n, d) / r
                cos_e = np.maximum(d[:, 2] / r, 0.0)
                g = np.where(cos_r > 0, cos_r * cos_e / r2, 0.0)
                lit = g > 1e-7
                if scene is not None and lit.any():
                    idx = np.flatnonzero(lit)
                    lit[idx] = _visible(scene, p[idx] + SHADOW_BIAS_M * n[idx], s, r[idx] - SHADOW_BIAS_M)
                out[a:a + chunk] += np.where(lit, g, 0.0)[:, None] * c[None]
        return out

    def bake(self, scene: Scene) -> np.ndarray:
        """Per-vertex fixture + ambient irradiance (V, 3) float32 with shadows; emissive vertices glow."""
        if self._vertex is None:
            e = self.fixture_irradiance(scene, scene.vertices, scene.vertex_normals) + self.ambient_rgb()
            glow = scene.emissive_vertices()
            if glow.any():
                e[glow] = self.diffuser_glow(scene.vertex_lamp[glow])
            self._vertex = e.astype(np.float32)
        return self._vertex

    def diffuser_glow(self, lamp_index: np.ndarray) -> np.ndarray:
        """Equivalent irradiance (N, 3) of a diffuser's own luminance (π · I0 / area): saturates."""
        fixtures = self.fixtures
        out = np.zeros((len(lamp_index), 3))
        for k, lamp in enumerate(fixtures):
            sel = lamp_index == k
            out[sel] = np.pi * lamp.intensity / (DIFFUSER_M[0] * lamp.length_m) * lamp.rgb
        return out

    def static(self, scene: Scene, prim: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """(N, 3) baked fixture + ambient irradiance at hits (triangle, barycentric u, v); 0 for misses."""
        vert = self.bake(scene)
        ok = prim >= 0
        tri = scene.triangles[np.maximum(prim, 0)]
        u, v = bary[:, 0:1], bary[:, 1:2]
        e = (1 - u - v) * vert[tri[:, 0]] + u * vert[tri[:, 1]] + v * vert[tri[:, 2]]
        return np.where(ok[:, None], e, np.float32(0.0)).astype(np.float32)

    def fixture_share(self, e_static: np.ndarray, e_total: np.ndarray) -> np.ndarray:
        """Share of each point's light that flickers (fixtures and their bounce, not the headlamp)."""
        ys, yt = e_static @ LUMA.astype(np.float32), e_total @ LUMA.astype(np.float32)
        return np.where(yt > 0, np.minimum(ys / np.maximum(yt, 1e-12), 1.0), 1.0).astype(np.float32)

    # ------------------------------------------------------------------ headlamp
    def headlamp_pose(self, world_T_lidar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lamp = self.headlamp
        assert lamp is not None
        r, t = world_T_lidar[:3, :3], world_T_lidar[:3, 3]
        return r @ np.asarray(lamp.position) + t, r @ np.asarray(lamp.axis)

    def headlamp_unshadowed(self, points: np.ndarray, normals: np.ndarray, world_T_lidar: np.ndarray
                            ) -> np.ndarray:
        """(N,) illuminance the headlamp at `world_T_lidar` would give each point (times its colour)."""
        lamp = self.headlamp
        if lamp is None or len(points) == 0:
            return np.zeros(len(points))
        o, axis = self.headlamp_pose(world_T_lidar)
        d = o - points.astype(np.float64)
        r2 = np.einsum("ij,ij->i", d, d)
        r = np.sqrt(r2)
        cos_r = np.einsum("ij,ij->i", normals.astype(np.float64), d) / r
        spot = headlamp_profile(-(d @ axis) / r)
        return np.where(cos_r > 0, lamp.intensity * spot * cos_r / r2, 0.0)

    def headlamp_visibility(self, scene: Scene, points: np.ndarray, normals: np.ndarray, world_T_lidar: np.ndarray,
                            lit: np.ndarray) -> np.ndarray:
        """(N,) float32 1 where the headlamp sees a point (shadow rays, only where `lit`), else 0."""
        vis = np.zeros(len(points), np.float32)
        idx = np.flatnonzero(lit)
        if len(idx):
            o, _ = self.headlamp_pose(world_T_lidar)
            p = points[idx].astype(np.float64) + SHADOW_BIAS_M * normals[idx].astype(np.float64)
            vis[idx] = _visible(scene, p, o, np.linalg.norm(o - p, axis=1) - SHADOW_BIAS_M)
        return vis

    def headlamp_irradiance(self, scene: Scene | None, points: np.ndarray, normals: np.ndarray,
                            world_T_lidar: np.ndarray, visibility: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) illuminance from the headlamp at `world_T_lidar`: hard shadows from shadow rays when `scene`
        is given, or the `visibility` given (0..1 per point), or none."""
        lamp = self.headlamp
        if lamp is None or len(points) == 0:
            return np.zeros((len(points), 3), np.float32)
        g = self.headlamp_unshadowed(points, normals, world_T_lidar)
        if visibility is not None:
            g = g * visibility
        elif scene is not None:
            g = g * self.headlamp_visibility(scene, points, normals, world_T_lidar, g > 1e-7)
        return (g[:, None] * lamp.rgb[None]).astype(np.float32)

    def irradiance(self, scene: Scene, points: np.ndarray, normals: np.ndarray,
                   world_T_lidar: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) relative illuminance at any surface points (fixtures, ambient and, given the rig pose, the
        headlamp; shadows included): the light a rendered pixel's albedo was multiplied by."""
        e = self.fixture_irradiance(scene, points, normals) + self.ambient_rgb()
        if world_T_lidar is not None:
            e = e + self.headlamp_irradiance(scene, points, normals, world_T_lidar)
        return e.astype(np.float32)

    def flicker(self, t_rows: np.ndarray, exposure_s: float) -> np.ndarray:
        return flicker_rows(t_rows, exposure_s, self.mains_hz, self.flicker_depth, self.flicker_phase)

    def describe(self) -> dict:
        """The lamps as the truth file records them."""
        return {"reference": f"mean fixture illuminance on the floor within {REFERENCE_RADIUS_M} m of (0, 0), "
                             "unshadowed (= --lux)",
                "units": "illuminance relative to the reference (times --lux: lux); a surface of albedo a renders "
                         "as a * E",
                "ambient_rgb": self.ambient_rgb().tolist(), "mains_hz": self.mains_hz,
                "flicker_depth": self.flicker_depth, "flicker_phase_rad": self.flicker_phase,
                "flicker": "fixture output 1 + depth * cos(2 pi * 2 mains_hz * t + phase), t in truth time (s since "
                           "the recording start); each image row integrates it over its own exposure",
                "shadow_samples": self.shadow_samples,
                "fixture_emission": "Lambertian downwards: I = intensity * cos(angle from nadir), spread over "
                                    "shadow_samples points along the tube",
                "headlamp_profile": {"full_deg": HEADLAMP_CONE_DEG[0], "edge_deg": HEADLAMP_CONE_DEG[1],
                                     "spill_deg": HEADLAMP_CONE_DEG[2], "spill": HEADLAMP_SPILL},
                "lamps": [{"name": lamp.name, "kind": lamp.kind, "position": list(lamp.position),
                           "axis": list(lamp.axis), "length_m": lamp.length_m, "cct_k": lamp.cct_k,
                           "rgb": lamp.rgb.tolist(), "intensity": lamp.intensity,
                           "frame": "world" if lamp.kind == "fixture" else "lidar"} for lamp in self.lamps]}


def _visible(scene: Scene, origins: np.ndarray, target: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """True where nothing lies between each origin and `target` (closer than `dist`)."""
    d = target - origins
    n = np.linalg.norm(d, axis=1, keepdims=True)
    hits = scene.cast(origins.astype(np.float32), (d / np.maximum(n, 1e-12)).astype(np.float32))
    return ~(hits.t < dist - 0.02)


def reference_points(step: float = 0.25) -> np.ndarray:
    """The floor points (N, 3) the reference illuminance is the mean over: the crossing's floor plan (arms
    1.2 m wide) within REFERENCE_RADIUS_M of its centre."""
    g = np.arange(-REFERENCE_RADIUS_M, REFERENCE_RADIUS_M + 1e-9, step)
    x, y = np.meshgrid(g, g)
    keep = (np.hypot(x, y) <= REFERENCE_RADIUS_M) & ((np.abs(x) <= 1.2) | (np.abs(y) <= 1.2))
    return np.stack([x[keep], y[keep], np.full(keep.sum(), 0.005)], 1)


def make_lighting(seed: int, fixtures: int, headlamp: bool, headlamp_gain: float, ambient: float,
                  mains_hz: float, flicker_depth: float, shadow_samples: int, ceiling_z, scene_cast=None
                  ) -> Lighting:
    """The lamps for `seed`, normalised so the fixtures give 1 at the reference point (unshadowed there).

    `ceiling_z(x, y)` is the ceiling height the fixtures hang from."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x1A3B]))
    lamps = []
    for k, (x, y, ax, length, cct, power) in enumerate(FIXTURES[:fixtures]):
        along = rng.uniform(-0.4, 0.4)
        x, y = (x + along, y) if ax == "x" else (x, y + along)
        z = float(ceiling_z(x, y)) - FIXTURE_DROP_M
        axis = (1.0, 0.0, 0.0) if ax == "x" else (0.0, 1.0, 0.0)
        lamps.append(Lamp(f"fixture_{k}", "fixture", (float(x), float(y), z), axis, length,
                          float(cct + rng.uniform(-250, 250)), float(power * rng.uniform(0.85, 1.15))))
    light = Lighting(tuple(lamps), 0.0, mains_hz, flicker_depth, float(rng.uniform(0, 2 * np.pi)), shadow_samples)
    ref = reference_points()
    up = np.tile([0.0, 0.0, 1.0], (len(ref), 1))
    e_ref = float(np.mean(light.fixture_irradiance(None, ref, up) @ LUMA)) if lamps else 1.0
    scale = 1.0 / e_ref
    lamps = [Lamp(lp.name, lp.kind, lp.position, lp.axis, lp.length_m, lp.cct_k, lp.intensity * scale)
             for lp in lamps]
    if headlamp:
        p = np.deg2rad(HEADLAMP_PITCH_DEG)
        lamps.append(Lamp("headlamp", "headlamp", HEADLAMP_MOUNT, (float(np.cos(p)), 0.0, float(-np.sin(p))), 0.0,
                          HEADLAMP_CCT_K, float(headlamp_gain)))
    return Lighting(tuple(lamps), ambient, mains_hz, flicker_depth, light.flicker_phase, shadow_samples)
