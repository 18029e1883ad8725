"""The simulated corridor intersection: one triangle mesh, per-triangle materials, ray casting, true colour.

Four corridors (2.4 m wide, 3 m high, arms reaching 17 m from the crossing) meet at the origin; free-standing
objects (boxes, a locker, bins, a drum, a chair, a cone, a crate) stand near the crossing, clear of the walls
and of the rig, so clustering has objects to find in every camera's view. World frame: x east, y north,
z up, metres, floor at z = 0. Object placement jitter and all texture noise come from the seed.

The ideal profile's mesh is flat quads; the field profile's (`tunnel.py`) is gridded surfaces with relief,
an arched profile, clutter against the walls and glowing lamp diffusers, lit by `Scene.lighting`. The same
objects stand in the same places in both (their placement draws come first from the same stream).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from calib.camera import srgb_encode

from . import textures, tunnel
from .lighting import Lighting, make_lighting
from .profile import IDEAL, SceneSpec, get_profile

HALF_WIDTH = 1.2
HEIGHT = 3.0
ARM_END = 17.0


@dataclass(frozen=True)
class Material:
    """Albedo (linear RGB, 0..1) with its texture pattern, and LiDAR reflectivity (0..255, 100 = white)."""

    name: str
    pattern: str
    albedo: tuple[float, float, float]
    reflectivity: float


MATERIALS: tuple[Material, ...] = (
    Material("wall", "wall", (0.55, 0.52, 0.45), 38.0),
    Material("end_wall", "wall", (0.35, 0.42, 0.50), 30.0),
    Material("floor", "floor", (0.22, 0.21, 0.20), 18.0),
    Material("ceiling", "ceiling", (0.70, 0.70, 0.66), 52.0),
    Material("cardboard", "cardboard", (0.45, 0.30, 0.16), 42.0),
    Material("locker", "painted", (0.18, 0.30, 0.22), 28.0),
    Material("bin_blue", "painted", (0.05, 0.16, 0.45), 22.0),
    Material("drum_orange", "painted", (0.75, 0.22, 0.04), 60.0),
    Material("chair", "painted", (0.09, 0.09, 0.10), 12.0),
    Material("cone", "painted", (0.85, 0.30, 0.02), 140.0),
    Material("crate_red", "painted", (0.50, 0.06, 0.05), 35.0),
    # the field profile's (appended, so the ideal mesh's material indices stay as they were)
    Material("shotcrete", "rock", (0.42, 0.40, 0.37), 30.0),
    Material("rock", "rock", (0.30, 0.28, 0.26), 24.0),
    Material("pipe", "painted", (0.28, 0.40, 0.33), 45.0),
    Material("cable", "painted", (0.04, 0.04, 0.045), 6.0),
    Material("lamp", "lamp", (1.0, 1.0, 1.0), 80.0),
)
MATERIAL_INDEX = {m.name: i for i, m in enumerate(MATERIALS)}
WET_DARKENING = 0.55  # a wet floor's albedo factor (water fills the pores)
WET_REFLECTIVITY = 0.12  # and its LiDAR reflectivity factor (a mirror returns little to the sensor)


@dataclass
class SceneObject:
    """A free-standing object: its id in the id buffer (1..), kind, and where it stands."""

    id: int
    kind: str
    material: str
    centre: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw_deg: float


@dataclass
class Hits:
    """Ray-casting result: distance along each (unit) ray (inf = miss), triangle index, unit normal."""

    t: np.ndarray
    prim: np.ndarray
    normal: np.ndarray
    bary: np.ndarray | None = None  # (..., 2) barycentric (u, v): point = (1-u-v) v0 + u v1 + v v2

    @property
    def hit(self) -> np.ndarray:
        return np.isfinite(self.t)


class _MeshBuilder:
    """Accumulates triangles with their material, object id and texture-coordinate offset; each `add` is one
    surface (one texture mapping, `uvmode` -1 = by the triangle's normal axis). With a grid `step` (field
    profile) boxes and frustums are gridded too, and `build` drops degenerate triangles."""

    def __init__(self, step: float = 0.0) -> None:
        self.step = step
        self.vertices: list[np.ndarray] = []
        self.triangles: list[np.ndarray] = []
        self.material: list[np.ndarray] = []
        self.object: list[np.ndarray] = []
        self.offset: list[np.ndarray] = []
        self.surface: list[np.ndarray] = []
        self.uvmode: list[np.ndarray] = []
        self.lamp: list[np.ndarray] = []
        self.count = 0

    def add(self, verts: np.ndarray, tris: np.ndarray, material: str, obj: int, offset: tuple[float, float],
            uvmode: int = -1, lamp: int = -1) -> None:
        self.vertices.append(np.asarray(verts, np.float64))
        self.triangles.append(np.asarray(tris, np.int64) + self.count)
        n = len(tris)
        self.material.append(np.full(n, MATERIAL_INDEX[material], np.int16))
        self.object.append(np.full(n, obj, np.int16))
        self.offset.append(np.tile(np.asarray(offset, np.float32), (n, 1)))
        self.surface.append(np.full(n, len(self.surface), np.int32))
        self.uvmode.append(np.full(n, uvmode, np.int8))
        self.lamp.append(np.full(len(verts), lamp, np.int16))
        self.count += len(verts)

    def quad(self, corner, eu, ev, material: str, obj: int = 0, offset=(0.0, 0.0)) -> None:
        c, u, v = (np.asarray(a, np.float64) for a in (corner, eu, ev))
        self.add(np.array([c, c + u, c + u + v, c + v]), np.array([[0, 1, 2], [0, 2, 3]]), material, obj, offset)

    def box(self, centre, size, yaw_deg: float, material: str, obj: int, offset) -> None:
        sx, sy, sz = (s / 2 for s in size)
        if self.step:
            cy, sy_ = np.cos(np.deg2rad(yaw_deg)), np.sin(np.deg2rad(yaw_deg))
            rot = np.array([[cy, -sy_, 0], [sy_, cy, 0], [0, 0, 1]])
            for axis in range(3):
                h = np.array([sx, sy, sz])
                eu_ax, ev_ax = [a for a in range(3) if a != axis]
                for sign in (-1, 1):
                    corner = -h.copy()
                    corner[axis] = sign * h[axis]
                    eu, ev, face = np.zeros(3), np.zeros(3), np.zeros(3)
                    eu[eu_ax], ev[ev_ax], face[axis] = 2 * h[eu_ax], 2 * h[ev_ax], sign
                    tunnel.plane(self, corner @ rot.T + np.asarray(centre), eu @ rot.T, ev @ rot.T, self.step / 2,
                                 material, face @ rot.T, obj, offset)
            return
        corners = np.array([[x, y, z] for z in (-sz, sz) for y in (-sy, sy) for x in (-sx, sx)])
        faces = np.array([[0, 2, 3], [0, 3, 1], [4, 5, 7], [4, 7, 6], [0, 1, 5], [0, 5, 4],
                          [2, 6, 7], [2, 7, 3], [0, 4, 6], [0, 6, 2], [1, 3, 7], [1, 7, 5]])
        self.add(_place(corners, centre, yaw_deg), faces, material, obj, offset)

    def frustum(self, base_centre, r_bottom: float, r_top: float, height: float, material: str, obj: int,
                offset, segments: int = 32) -> None:
        if self.step:
            c = np.asarray(base_centre, np.float64)
            nz = max(1, int(np.ceil(height / (self.step / 2))))
            nr = max(1, int(np.ceil(max(r_bottom, r_top) / (self.step / 2))))
            a, t = np.meshgrid(np.linspace(0, 2 * np.pi, segments + 1), np.linspace(0, 1, nz + 1))
            radial = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], -1)
            r = r_bottom + (r_top - r_bottom) * t
            side = c + r[..., None] * radial + (height * t)[..., None] * np.array([0, 0, 1.0])
            tunnel.surface(self, side, radial, material, obj, offset, -1)
            a, f = np.meshgrid(np.linspace(0, 2 * np.pi, segments + 1), np.linspace(0, 1, nr + 1))
            disc = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], -1) * f[..., None]
            for z, rr, up in ((0.0, r_bottom, -1.0), (height, r_top, 1.0)):
                cap = c + rr * disc + np.array([0, 0, z])
                tunnel.surface(self, cap, np.broadcast_to(np.array([0, 0, up]), cap.shape), material, obj, offset,
                               tunnel.UV_XY)
            return
        a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
        ring0 = np.stack([r_bottom * np.cos(a), r_bottom * np.sin(a), np.zeros_like(a)], 1)
        ring1 = np.stack([r_top * np.cos(a), r_top * np.sin(a), np.full_like(a, height)], 1)
        verts = np.vstack([ring0, ring1, [[0, 0, 0], [0, 0, height]]])
        i = np.arange(segments)
        j = (i + 1) % segments
        side = np.concatenate([np.stack([i, j, j + segments], 1), np.stack([i, j + segments, i + segments], 1)])
        bottom = np.stack([np.full(segments, 2 * segments), j, i], 1)
        top = np.stack([np.full(segments, 2 * segments + 1), i + segments, j + segments], 1)
        self.add(verts + np.asarray(base_centre), np.concatenate([side, bottom, top]), material, obj, offset)

    def build(self) -> tuple[np.ndarray, ...]:
        """(vertices, triangles, material, object, texture offset, surface, uvmode, vertex lamp)."""
        verts, tris = np.concatenate(self.vertices), np.concatenate(self.triangles)
        rest = [np.concatenate(a) for a in (self.material, self.object, self.offset, self.surface, self.uvmode)]
        if self.step:
            v = verts[tris]
            keep = np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1) > 1e-9
            tris, rest = tris[keep], [a[keep] for a in rest]
        return (verts, tris, *rest, np.concatenate(self.lamp))


def _place(points: np.ndarray, centre, yaw_deg: float) -> np.ndarray:
    c, s = np.cos(np.deg2rad(yaw_deg)), np.sin(np.deg2rad(yaw_deg))
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return points @ rot.T + np.asarray(centre, np.float64)


def _structure(b: _MeshBuilder, rng: np.random.Generator) -> None:
    """Floor, ceiling and walls; every surface gets its own texture offset so no two look alike."""
    w, e, h = HALF_WIDTH, ARM_END, HEIGHT

    def off() -> tuple[float, float]:
        return tuple(rng.uniform(0, 150, 2))
    # floor and ceiling: the east-west corridor and the two halves of the north-south one
    for z, mat, sign in ((0.0, "floor", 1), (h, "ceiling", -1)):
        for x0, y0, dx, dy in ((-e, -w, 2 * e, 2 * w), (-w, w, 2 * w, e - w), (-w, -e, 2 * w, e - w)):
            if sign > 0:
                b.quad((x0, y0, z), (dx, 0, 0), (0, dy, 0), mat, offset=off())
            else:
                b.quad((x0, y0, z), (0, dy, 0), (dx, 0, 0), mat, offset=off())
    # side walls, two per quadrant, ending at the corners of the crossing
    for sx in (-1, 1):
        for sy in (-1, 1):
            b.quad((sx * w, sy * w, 0), (sx * (e - w), 0, 0), (0, 0, h), "wall", offset=(off()[0], 0.0))
            b.quad((sx * w, sy * w, 0), (0, sy * (e - w), 0), (0, 0, h), "wall", offset=(off()[0], 0.0))
    for s in (-1, 1):
        b.quad((s * e, -w, 0), (0, 2 * w, 0), (0, 0, h), "end_wall", offset=(off()[0], 0.0))
        b.quad((-w, s * e, 0), (2 * w, 0, 0), (0, 0, h), "end_wall", offset=(off()[0], 0.0))


def _objects(b: _MeshBuilder, rng: np.random.Generator) -> list[SceneObject]:
    """Objects in all four arms near the crossing, 1.8-5 m out, at least 0.3 m from the walls."""
    layout = [  # kind, material, arm direction (deg), distance along arm, lateral offset, size
        ("box", "cardboard", 0, 2.4, 0.45, (0.6, 0.5, 0.5)),
        ("locker", "locker", 0, 4.6, -0.55, (0.45, 0.4, 1.4)),
        ("bin", "bin_blue", 90, 2.2, -0.5, (0.5, 0.5, 0.8)),
        ("chair", "chair", 90, 4.0, 0.45, (0.45, 0.45, 0.9)),
        ("drum", "drum_orange", 180, 2.6, -0.45, (0.6, 0.6, 0.9)),
        ("crate", "crate_red", 180, 4.4, 0.5, (0.4, 0.4, 0.3)),
        ("cone", "cone", 270, 2.3, 0.5, (0.36, 0.36, 0.7)),
        ("box", "cardboard", 270, 4.2, -0.45, (0.5, 0.4, 0.7)),
    ]
    objects = []
    for k, (kind, mat, arm, along, lateral, size) in enumerate(layout, start=1):
        a = np.deg2rad(arm)
        along += rng.uniform(-0.25, 0.25)
        lateral += rng.uniform(-0.08, 0.08)
        x = along * np.cos(a) - lateral * np.sin(a)
        y = along * np.sin(a) + lateral * np.cos(a)
        yaw = float(rng.uniform(-30, 30))
        offset = tuple(rng.uniform(0, 200, 2))
        sx, sy, sz = size
        if kind in ("box", "locker", "crate"):
            b.box((x, y, sz / 2), size, yaw, mat, k, offset)
        elif kind in ("bin", "drum"):
            b.frustum((x, y, 0), sx / 2, sx / 2 * (0.9 if kind == "bin" else 1.0), sz, mat, k, offset)
        elif kind == "cone":
            b.box((x, y, 0.015), (sx, sy, 0.03), yaw, mat, k, offset)
            b.frustum((x, y, 0.03), sx * 0.4, 0.025, sz - 0.03, mat, k, offset)
        elif kind == "chair":
            seat_h = 0.45
            b.box((x, y, seat_h), (sx, sy, 0.04), yaw, mat, k, offset)
            for lx in (-1, 1):
                for ly in (-1, 1):
                    leg = _place(np.array([[lx * (sx / 2 - 0.03), ly * (sy / 2 - 0.03), 0.0]]), (x, y, 0), yaw)[0]
                    b.box((leg[0], leg[1], seat_h / 2), (0.035, 0.035, seat_h), yaw, mat, k, offset)
            back = _place(np.array([[-(sx / 2 - 0.02), 0.0, 0.0]]), (x, y, 0), yaw)[0]
            b.box((back[0], back[1], seat_h + 0.25), (0.04, sy, 0.46), yaw, mat, k, offset)
        objects.append(SceneObject(k, kind, mat, (float(x), float(y), sz / 2), size, yaw))
    return objects


@dataclass
class Scene:
    """The mesh, its per-triangle attributes and a ray caster; build with `build_scene(seed)`.

    Field-profile scenes also carry each triangle's surface and texture mapping, the lamps (`lighting`), the
    lamp index of the glowing diffusers' vertices and the spec they were built from."""

    seed: int
    vertices: np.ndarray  # (V, 3) float64
    triangles: np.ndarray  # (T, 3) int64
    tri_material: np.ndarray  # (T,) int16 index into MATERIALS
    tri_object: np.ndarray  # (T,) int16, 0 = floor/walls/ceiling, k = objects[k-1]
    tri_offset: np.ndarray  # (T, 2) float32 texture offset (so objects do not share the walls' noise)
    objects: list[SceneObject]
    noise: textures.NoiseTables = field(repr=False)
    spec: SceneSpec = field(default_factory=SceneSpec)
    tri_surface: np.ndarray | None = field(default=None, repr=False)  # (T,) int32 (gridded scenes)
    tri_uvmode: np.ndarray | None = field(default=None, repr=False)  # (T,) int8 texture mapping (gridded)
    vertex_lamp: np.ndarray | None = field(default=None, repr=False)  # (V,) int16, ≥ 0: a lamp's diffuser
    lighting: Lighting | None = field(default=None, repr=False)
    _caster: o3d.t.geometry.RaycastingScene = field(init=False, repr=False)
    _tri_normal: np.ndarray = field(init=False, repr=False)
    _tri_axis: np.ndarray = field(init=False, repr=False)
    _vertex_normals: np.ndarray | None = field(init=False, repr=False, default=None)
    _wet: np.float32 | None = field(init=False, repr=False, default=None)
    tri_plane: np.ndarray = field(init=False, repr=False)  # (T,) int32: triangles sharing plane and texture

    def __post_init__(self) -> None:
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(self.vertices.astype(np.float32))
        mesh.triangle.indices = o3d.core.Tensor(self.triangles.astype(np.int32))
        self._caster = o3d.t.geometry.RaycastingScene()
        self._caster.add_triangles(mesh)
        v = self.vertices[self.triangles]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        self._tri_normal = (n / np.linalg.norm(n, axis=1, keepdims=True)).astype(np.float32)
        self._tri_axis = np.argmax(np.abs(self._tri_normal), axis=1).astype(np.int8)
        if self.tri_surface is not None:
            # gridded surfaces are smooth within themselves, and one texture mapping each
            self.tri_plane = self.tri_surface.astype(np.int32)
            return
        # one id per textured plane: the albedo is continuous across triangles with the same id, so an image
        # sample of one id may stand in for a nearby point of the same id (the camera's warping renderer)
        offset_d = np.einsum("ij,ij->i", self._tri_normal.astype(np.float64), v[:, 0])
        key = np.column_stack([np.round(self._tri_normal, 4), np.round(offset_d, 4), self.tri_material,
                               self.tri_offset, self._tri_axis])
        self.tri_plane = np.unique(key, axis=0, return_inverse=True)[1].reshape(-1).astype(np.int32)

    # ------------------------------------------------------------------ geometry queries
    def cast(self, origins: np.ndarray, directions: np.ndarray, bary: bool = False) -> Hits:
        """Cast rays (unit directions, world frame); misses get t = inf and prim = -1."""
        rays = np.concatenate([np.broadcast_to(origins, directions.shape), directions], axis=-1)
        flat = np.ascontiguousarray(rays.reshape(-1, 6), dtype=np.float32)
        ans = self._caster.cast_rays(o3d.core.Tensor(flat), nthreads=CAST_THREADS)
        t = ans["t_hit"].numpy()
        prim = ans["primitive_ids"].numpy().astype(np.int64)
        miss = ~np.isfinite(t)
        prim[miss] = -1
        normal = self._tri_normal[np.maximum(prim, 0)]
        shape = directions.shape[:-1]
        uv = ans["primitive_uvs"].numpy().reshape(shape + (2,)) if bary else None
        return Hits(t.reshape(shape), prim.reshape(shape), normal.reshape(shape + (3,)), uv)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance from each point to the nearest surface (metres)."""
        q = o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32))
        return self._caster.compute_distance(q).numpy()

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest surface point and its triangle for each query point."""
        q = o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32))
        ans = self._caster.compute_closest_points(q)
        return ans["points"].numpy().astype(np.float64), ans["primitive_ids"].numpy().astype(np.int64)

    @property
    def vertex_normals(self) -> np.ndarray:
        """(V, 3) float32 area-weighted normals (smooth within a surface; surfaces do not share vertices)."""
        if self._vertex_normals is None:
            v = self.vertices[self.triangles]
            n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
            acc = np.zeros((len(self.vertices), 3))
            for k in range(3):
                np.add.at(acc, self.triangles[:, k], n)
            norm = np.linalg.norm(acc, axis=1, keepdims=True)
            self._vertex_normals = (acc / np.maximum(norm, 1e-12)).astype(np.float32)
        return self._vertex_normals

    def smooth_normals(self, prim: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """(N, 3) interpolated vertex normals at hits (the shading normal of relief)."""
        vn = self.vertex_normals
        tri = self.triangles[np.maximum(prim, 0)]
        u, v = bary[:, 0:1], bary[:, 1:2]
        n = (1 - u - v) * vn[tri[:, 0]] + u * vn[tri[:, 1]] + v * vn[tri[:, 2]]
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)

    def emissive_vertices(self) -> np.ndarray:
        if self.vertex_lamp is None:
            return np.zeros(len(self.vertices), bool)
        return self.vertex_lamp >= 0

    # ------------------------------------------------------------------ appearance
    def _uv(self, points: np.ndarray, prim: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = points.astype(np.float32)
        if self.tri_uvmode is None:
            axis = self._tri_axis[prim]
        else:
            mode = self.tri_uvmode[prim]
            axis = np.where(mode < 0, self._tri_axis[prim], mode)
        u = np.where(axis == 0, p[:, 1], p[:, 0])
        v = np.where(axis == 2, p[:, 1], p[:, 2])
        if self.tri_uvmode is not None and np.any(axis >= tunnel.UV_ARCH_X):
            arch = axis >= tunnel.UV_ARCH_X
            along_x = axis == tunnel.UV_ARCH_X
            lateral = np.where(along_x, p[:, 1], p[:, 0])
            theta = np.arctan2((p[:, 2] - tunnel.SPRING_M) / tunnel.RISE_M, lateral / np.float32(HALF_WIDTH))
            arc = (np.float32(np.pi / 2) - theta) * np.float32((HALF_WIDTH + tunnel.RISE_M) / 2)
            u = np.where(arch, np.where(along_x, p[:, 0], p[:, 1]), u)
            v = np.where(arch, arc, v).astype(np.float32)
        off = self.tri_offset[prim]
        return u + off[:, 0], v + off[:, 1]

    def albedo(self, points: np.ndarray, prim: np.ndarray) -> np.ndarray:
        """Linear RGB albedo (N, 3) float32 at surface points on triangles `prim` (-1 → black)."""
        points = np.asarray(points).reshape(-1, 3)
        prim = np.asarray(prim).reshape(-1)
        out = np.zeros((len(prim), 3), np.float32)
        valid = prim >= 0
        if not valid.any():
            return out
        idx = np.flatnonzero(valid)
        u, v = self._uv(points[idx], prim[idx])
        mat = self.tri_material[prim[idx]]
        for m in np.unique(mat):
            sel = mat == m
            material = MATERIALS[int(m)]
            base = np.asarray(material.albedo, np.float32)
            out[idx[sel]] = textures.PATTERNS[material.pattern](self.noise, u[sel], v[sel], base)
        if self.spec.wet_floor > 0:
            wet = self.wetness(points[idx], prim[idx])
            out[idx] *= (1 - (1 - np.float32(WET_DARKENING)) * wet)[:, None]
        return np.clip(out, 0.0, 1.0)

    def wetness(self, points: np.ndarray, prim: np.ndarray) -> np.ndarray:
        """0..1 per surface point: 1 inside a puddle on the floor (field profile), 0 elsewhere."""
        share = self.spec.wet_floor
        out = np.zeros(len(prim), np.float32)
        if share <= 0:
            return out
        floor = (prim >= 0) & (self.tri_material[np.maximum(prim, 0)] == MATERIAL_INDEX["floor"])
        if floor.any():
            p = points[floor].astype(np.float32)
            out[floor] = np.clip((self._puddles(p[:, 0], p[:, 1]) - self._wet_level()) / np.float32(0.04), 0, 1)
        return out

    def _puddles(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.noise.fbm(x + np.float32(41.0), y + np.float32(23.0), (1.6, 0.7, 0.3), 4)

    def _wet_level(self) -> np.float32:
        """The puddle noise level that leaves `spec.wet_floor` of the floor wet (measured on the floor)."""
        if self._wet is None:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x3E7]))
            x = rng.uniform(-ARM_END, ARM_END, 40000).astype(np.float32)
            y = rng.uniform(-HALF_WIDTH, HALF_WIDTH, 40000).astype(np.float32)
            self._wet = np.float32(np.quantile(self._puddles(x, y), 1 - self.spec.wet_floor))
        return self._wet

    def reflectivity(self, prim: np.ndarray) -> np.ndarray:
        """Material LiDAR reflectivity per triangle (0 for misses)."""
        table = np.array([m.reflectivity for m in MATERIALS], np.float32)
        return np.where(prim >= 0, table[self.tri_material[np.maximum(prim, 0)]], np.float32(0.0))

    def plane_id(self, prim: np.ndarray) -> np.ndarray:
        """Textured-plane id per triangle (-1 = miss)."""
        return np.where(prim >= 0, self.tri_plane[np.maximum(prim, 0)], -1).astype(np.int32)

    def object_id(self, prim: np.ndarray) -> np.ndarray:
        """Object id per triangle (0 = structure, -1 = miss)."""
        return np.where(prim >= 0, self.tri_object[np.maximum(prim, 0)], -1)

    def true_colour(self, points: np.ndarray) -> np.ndarray:
        """Ground-truth colour (N, 3) float in 0..1 sRGB: the nearest surface's albedo as an ideal camera
        (identity response, exposed so albedo 1 reads 1) sees it at 480 lx of uniform light; the truth fused
        colours are scored against. Under the field profile's lamps a pixel shows albedo × the light there
        (`lighting.irradiance`), which this colour leaves out on purpose."""
        surface, prim = self.closest(np.asarray(points, np.float64).reshape(-1, 3))
        return srgb_encode(self.albedo(surface, prim)).astype(np.float64)

    def to_legacy_mesh(self) -> o3d.geometry.TriangleMesh:
        """The geometry as an Open3D legacy mesh, with normals, for viewing or export."""
        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(self.vertices),
                                         o3d.utility.Vector3iVector(self.triangles.astype(np.int32)))
        mesh.compute_vertex_normals()
        return mesh


CAST_THREADS = 0  # Open3D threads per cast (0: all); camera worker processes set 1, one core each


def build_scene(seed: int = 0, profile=IDEAL) -> Scene:
    """The corridor intersection for `seed` under `profile` (same seed and profile, same scene)."""
    prof = get_profile(profile)
    spec = prof.scene
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5CE7E]))
    field_scene = spec.gridded or prof.light.lamps
    noise = textures.NoiseTables(seed, fast=field_scene)
    if not field_scene:
        b = _MeshBuilder()
        _structure(b, rng)
        objects = _objects(b, rng)
        verts, tris, mat, obj, off, *_ = b.build()
        return Scene(seed, verts, tris, mat, obj, off, objects, noise, spec)
    # the field scene: the ideal structure's draws are made (and its quads dropped) so the objects stand where
    # they stand in the ideal scene; the gridded structure takes its own stream
    _structure(_MeshBuilder(), rng)
    b = _MeshBuilder(spec.mesh_step_m)
    objects = _objects(b, rng)
    frng = np.random.default_rng(np.random.SeedSequence([seed, 0xF1E7D]))
    tunnel.structure(b, frng, noise, spec)
    if spec.clutter:
        wall_h = tunnel.SPRING_M if spec.tunnel == "arch" else HEIGHT
        for k, kind, mat_name, centre, size in tunnel.clutter(b, frng, noise, spec, len(objects) + 1, wall_h):
            objects.append(SceneObject(k, kind, mat_name, tuple(float(c) for c in centre),
                                       tuple(float(c) for c in size), 0.0))
    lighting = None
    if prof.light.lamps:
        ls = prof.light
        lighting = make_lighting(seed, ls.fixtures, ls.headlamp, ls.headlamp_gain, ls.ambient, ls.mains_hz,
                                 ls.flicker_depth, ls.shadow_samples,
                                 lambda x, y: tunnel.ceiling_height(spec.tunnel, x, y))
        tunnel.lamp_housings(b, lighting.fixtures, spec.mesh_step_m)
    verts, tris, mat, obj, off, surf, uvmode, lamp = b.build()
    return Scene(seed, verts, tris, mat, obj, off, objects, noise, spec, surf, uvmode, lamp, lighting)
