"""The field profile's geometry: gridded surfaces with relief, an arched or irregular profile, clutter, lamps.

Every surface is a grid of triangles (`SceneSpec.mesh_step_m`, 10 cm) displaced along its normal by seeded
value noise (a few cm of relief on walls and vault, millimetres on the floor), tapered to nothing at the
surface's edges so corners and junctions stay closed. Each grid is one *surface*: one texture mapping
(`uvmode`), one id for the warping renderer's planar test (the relief is smooth within it) and normals
facing the open tunnel (or out of an object), which the lighting needs. The arch profile puts barrel vaults
on walls 2 m high (crown at 3 m, as the box's ceiling) and a groin vault over the crossing, where the two
vaults meet along its diagonals.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .lighting import DIFFUSER_M, Lamp

if TYPE_CHECKING:
    from .profile import SceneSpec
    from .scene import _MeshBuilder
    from .textures import NoiseTables

SPRING_M = 2.0  # arch: the walls' height, where the vault springs
RISE_M = 1.0  # arch: crown above the springing line
TAPER_M = 0.25  # relief fades to nothing this close to a surface's edge
UV_YZ, UV_XZ, UV_XY, UV_ARCH_X, UV_ARCH_Y = 0, 1, 2, 3, 4  # texture mappings (the first three: by normal axis)
IRREGULAR_M = 0.10  # irregular profile: undulation of walls and ceiling
CABLE_RADIUS_M = 0.012


def grid_triangles(nu: int, nv: int, flip: bool = False) -> np.ndarray:
    """Two triangles per cell of a (nv+1) × (nu+1) vertex grid (row-major)."""
    j, i = np.meshgrid(np.arange(nu), np.arange(nv))
    v00 = (i * (nu + 1) + j).ravel()
    v01, v10 = v00 + 1, v00 + nu + 1
    v11 = v10 + 1
    if flip:
        return np.concatenate([np.stack([v00, v11, v01], 1), np.stack([v00, v10, v11], 1)])
    return np.concatenate([np.stack([v00, v01, v11], 1), np.stack([v00, v11, v10], 1)])


def _steps(length: float, step: float) -> int:
    return max(1, int(np.ceil(length / step - 1e-9)))


def _grid_normals(p: np.ndarray) -> np.ndarray:
    n = np.cross(np.gradient(p, axis=1), np.gradient(p, axis=0))
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    return np.where(norm > 1e-12, n / np.maximum(norm, 1e-12), 0.0)


class Relief:
    """Seeded roughness (and undulation) of a surface as a function of its texture coordinates."""

    def __init__(self, noise: NoiseTables, amplitude: float, undulation: float = 0.0) -> None:
        self.noise, self.amplitude, self.undulation = noise, amplitude, undulation

    def height(self, u: np.ndarray, v: np.ndarray, key: float) -> np.ndarray:
        if self.amplitude <= 0 and self.undulation <= 0:
            return np.zeros(u.shape)
        uu, vv = (u + 37.0 * key).astype(np.float32), (v + 11.0 * key).astype(np.float32)
        h = self.amplitude * self.noise.fbm(uu, vv, (0.9, 0.45, 0.22), 5).astype(np.float64)
        if self.undulation > 0:
            h += self.undulation * 2 * (self.noise.value(uu, vv, 2.6, 3).astype(np.float64) - 0.5)
        return h


def surface(b: _MeshBuilder, p: np.ndarray, face: np.ndarray, material: str, obj: int, offset, uvmode: int,
            relief: Relief | None = None, size: tuple[float, float] = (1.0, 1.0), uv: tuple | None = None,
            lamp: int = -1) -> None:
    """Add the grid `p` (nv+1, nu+1, 3) as one surface, normals turned towards `face` (same shape), displaced
    by `relief` (evaluated at texture coordinates `uv`, tapered near the edges; `size` = the grid's extent)."""
    nv, nu = p.shape[0] - 1, p.shape[1] - 1
    n = _grid_normals(p)
    flip = float(np.sum(n * face)) < 0
    if flip:
        n = -n
    if relief is not None and uv is not None:
        s, t = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1))
        edge = np.minimum(np.minimum(s, 1 - s) * size[0], np.minimum(t, 1 - t) * size[1])
        u = edge / TAPER_M
        taper = np.clip(u, 0, 1) ** 2 * (3 - 2 * np.clip(u, 0, 1))
        p = p + n * (relief.height(uv[0], uv[1], float(b.count % 97)) * taper)[..., None]
    b.add(p.reshape(-1, 3), grid_triangles(nu, nv, flip), material, obj, offset, uvmode=uvmode, lamp=lamp)


def plane(b: _MeshBuilder, corner, eu, ev, step: float, material: str, face, obj: int = 0, offset=(0.0, 0.0),
          relief: Relief | None = None, top=None, lamp: int = -1) -> None:
    """A gridded parallelogram corner + s·eu + t·ev (t scaled by top(s) when given: a shaped end wall)."""
    c, u, v = (np.asarray(a, np.float64) for a in (corner, eu, ev))
    lu, lv = float(np.linalg.norm(u)), float(np.linalg.norm(v))
    nu, nv = _steps(lu, step), _steps(lv, step)
    s, t = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1))
    if top is not None:
        t = t * top(s)
    p = c + s[..., None] * u + t[..., None] * v
    normal = np.cross(u, v)
    axis = int(np.argmax(np.abs(normal)))
    uvmode = (UV_YZ, UV_XZ, UV_XY)[axis]
    uu = p[..., 1] if axis == 0 else p[..., 0]
    vv = p[..., 1] if axis == 2 else p[..., 2]
    surface(b, p, np.broadcast_to(np.asarray(face, np.float64), p.shape), material, obj, offset, uvmode, relief,
            (lu, lv), (uu, vv), lamp)


def vault(b: _MeshBuilder, along: str, span: tuple[float, float], step: float, offset, relief: Relief | None,
          groin: int = 0, material: str = "shotcrete") -> None:
    """A barrel vault over the tunnel along x or y between span[0] and span[1]; `groin` ±1: the quarter of the
    crossing this vault covers on that side (its span then narrows to the diagonals)."""
    w = 1.2
    nt = 2 * _steps(np.pi * (w + RISE_M) / 4, step)  # even: the crown is a grid row (the groins meet there)
    lo, hi = span
    ns = _steps(w if groin else abs(hi - lo), step)
    s, t = np.meshgrid(np.linspace(0, 1, ns + 1), np.linspace(0, 1, nt + 1))
    theta = np.pi * t
    c = w * np.cos(theta)
    z = SPRING_M + RISE_M * np.sin(theta)
    a = groin * (np.abs(c) + s * (w - np.abs(c))) if groin else lo + s * (hi - lo)
    x, y = (a, c) if along == "x" else (c, a)
    p = np.stack([x, y, z], -1)
    face = np.stack([np.zeros_like(x), -y, SPRING_M - z], -1) if along == "x" else \
        np.stack([-x, np.zeros_like(x), SPRING_M - z], -1)
    arc = (np.pi / 2 - theta) * (w + RISE_M) / 2
    uv = (a, arc)
    surface(b, p, face, material, 0, offset, UV_ARCH_X if along == "x" else UV_ARCH_Y, relief,
            (abs(hi - lo) if not groin else w, np.pi * (w + RISE_M) / 2), uv)


def arch_top(y: np.ndarray) -> np.ndarray:
    """The arch profile's height above the floor at lateral offset y."""
    w = 1.2
    return SPRING_M + RISE_M * np.sqrt(np.clip(1 - (y / w) ** 2, 0.0, 1.0))


def ceiling_height(tunnel: str, x: float, y: float) -> float:
    """Ceiling (or vault) height at plan position (x, y): where the fixtures hang."""
    if tunnel != "arch":
        return 3.0
    return float(max(arch_top(np.asarray(y)), arch_top(np.asarray(x))))  # inside an arm the other is the spring


def structure(b: _MeshBuilder, rng: np.random.Generator, noise: NoiseTables, spec: SceneSpec) -> None:
    """Floor, walls, end walls and ceiling or vaults of the crossing (see the module docstring)."""
    w, e, h = 1.2, 17.0, 3.0
    step = spec.mesh_step_m
    rough = Relief(noise, spec.relief_m, IRREGULAR_M if spec.tunnel == "irregular" else 0.0)
    flat = Relief(noise, spec.floor_relief_m)
    arch = spec.tunnel == "arch"
    wall_h = SPRING_M + 0.02 if arch else h
    wall_mat = "shotcrete" if spec.tunnel != "box" else "wall"

    def off() -> tuple[float, float]:
        return tuple(rng.uniform(0, 150, 2))
    up, down = (0, 0, 1), (0, 0, -1)
    for x0, y0, dx, dy in ((-e, -w, 2 * e, 2 * w), (-w, w, 2 * w, e - w), (-w, -e, 2 * w, e - w)):
        plane(b, (x0, y0, 0.0), (dx, 0, 0), (0, dy, 0), step, "floor", up, offset=off(), relief=flat)
        if not arch:
            plane(b, (x0, y0, h), (dx, 0, 0), (0, dy, 0), step, "ceiling", down, offset=off(), relief=rough)
    for sx in (-1, 1):
        for sy in (-1, 1):
            plane(b, (sx * w, sy * w, 0), (sx * (e - w), 0, 0), (0, 0, wall_h), step, wall_mat, (0, -sy, 0),
                  offset=(off()[0], 0.0), relief=rough)
            plane(b, (sx * w, sy * w, 0), (0, sy * (e - w), 0), (0, 0, wall_h), step, wall_mat, (-sx, 0, 0),
                  offset=(off()[0], 0.0), relief=rough)
    top = (lambda s: (arch_top(-w + 2 * w * s) + 0.05) / h) if arch else None
    for s in (-1, 1):
        plane(b, (s * e, -w, 0), (0, 2 * w, 0), (0, 0, h), step, wall_mat, (-s, 0, 0), offset=(off()[0], 0.0),
              relief=rough, top=top)
        plane(b, (-w, s * e, 0), (2 * w, 0, 0), (0, 0, h), step, wall_mat, (0, -s, 0), offset=(off()[0], 0.0),
              relief=rough, top=top)
    if arch:
        for s in (-1, 1):
            vault(b, "x", (s * w, s * e), step, off(), rough)
            vault(b, "y", (s * w, s * e), step, off(), rough)
            vault(b, "x", (0, 0), step, off(), rough, groin=s)
            vault(b, "y", (0, 0), step, off(), rough, groin=s)


def tube(b: _MeshBuilder, path: np.ndarray, radius: float, step: float, material: str, obj: int, offset,
         segments: int = 12) -> None:
    """A tube of `radius` along the polyline `path` (M, 3), as one surface facing outwards."""
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    ref = np.where(np.abs(tangent[:, 2:3]) < 0.9, np.array([[0, 0, 1.0]]), np.array([[1.0, 0, 0]]))
    n1 = np.cross(tangent, ref)
    n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
    n2 = np.cross(tangent, n1)
    a = np.linspace(0, 2 * np.pi, segments + 1)[:, None, None]
    radial = np.cos(a) * n1[None] + np.sin(a) * n2[None]  # (segments+1, M, 3)
    p = path[None] + radius * radial
    surface(b, p, radial, material, obj, offset, UV_XY if material == "rock" else UV_XZ)


def clutter(b: _MeshBuilder, rng: np.random.Generator, noise: NoiseTables, spec: SceneSpec, first_id: int,
            wall_height: float) -> list[tuple[int, str, str, tuple, tuple]]:
    """Pipes with brackets, a sagging cable and a rock pile against the walls; (id, kind, material, centre,
    size) of each."""
    w, step = 1.2, spec.mesh_step_m
    out = []
    k = first_id
    # two pipes along the north wall of the east arm, on brackets every 2 m
    x0, x1 = 2.2, 15.6
    for radius, z in ((0.06, 1.72), (0.04, 1.50)):
        y = w - 0.14 - radius
        xs = np.linspace(x0, x1, _steps(x1 - x0, 0.25) + 1)
        tube(b, np.stack([xs, np.full_like(xs, y), np.full_like(xs, z)], 1), radius, step, "pipe", k,
             tuple(rng.uniform(0, 100, 2)), segments=16)
        out.append((k, "pipe", "pipe", ((x0 + x1) / 2, y, z), (x1 - x0, 2 * radius, 2 * radius)))
        k += 1
    for xb in np.arange(x0 + 0.3, x1, 2.0):
        b.box((xb, w - 0.1, 1.61), (0.05, 0.2, 0.34), 0.0, "pipe", k, (0.0, 0.0))
    out.append((k, "brackets", "pipe", ((x0 + x1) / 2, w - 0.1, 1.61), (x1 - x0, 0.2, 0.34)))
    k += 1
    # a cable along the south wall of the west arm, sagging between hooks 1.6 m apart
    hooks = np.arange(-2.2, -16.0, -1.6)
    xs = np.linspace(hooks[0], hooks[-1], _steps(abs(hooks[-1] - hooks[0]), 0.1) + 1)
    phase = (xs - hooks[0]) / -1.6
    sag = 0.09 * (1 - (2 * (phase - np.floor(phase)) - 1) ** 2)
    zc = min(1.92, wall_height - 0.1) - sag
    tube(b, np.stack([xs, np.full_like(xs, -w + 0.04), zc], 1), CABLE_RADIUS_M, step, "cable", k, (0.0, 0.0),
         segments=8)
    out.append((k, "cable", "cable", (float(xs.mean()), -w + 0.04, float(zc.mean())),
                (float(abs(xs[-1] - xs[0])), 0.03, 0.12)))
    k += 1
    # a rock pile against the east wall of the north arm
    cx, cy, radius, height = w - 0.15, 6.4 + rng.uniform(-0.3, 0.3), 0.8, 0.45
    nr, na = _steps(radius, step / 2), 48
    r, a = np.meshgrid(np.linspace(0, 1, nr + 1), np.linspace(0, 2 * np.pi, na + 1))
    px, py = cx + radius * r * np.cos(a), cy + radius * r * np.sin(a)
    lumps = noise.fbm(px.astype(np.float32) * 3.1, py.astype(np.float32) * 3.1, (0.5, 0.25, 0.12), 2)
    pz = np.maximum(height * (1 - r ** 1.6) * (1 + 0.5 * lumps), 0.0) + 0.002
    px = np.minimum(px, w - 0.005)
    p = np.stack([px, py, pz], -1)
    face = p - np.array([cx, cy, -0.5])
    surface(b, p, face, "rock", k, tuple(rng.uniform(0, 100, 2)), UV_XY)
    out.append((k, "rock_pile", "rock", (cx, cy, height / 2), (radius, 2 * radius, height)))
    return out


def lamp_housings(b: _MeshBuilder, fixtures: tuple[Lamp, ...], step: float) -> None:
    """The fixtures' glowing diffusers (their vertices carry the lamp's index: they are emissive)."""
    for k, lamp in enumerate(fixtures):
        c = np.asarray(lamp.position)
        ax = np.asarray(lamp.axis)
        side = np.cross(ax, [0.0, 0.0, 1.0])
        wd, ht = DIFFUSER_M
        length = lamp.length_m
        # the lamp's light leaves from `position`, just below the diffuser, so its own housing casts no shadow
        base = c - ax * length / 2 - side * wd / 2 + np.array([0, 0, 0.01])
        plane(b, base, ax * length, side * wd, step, "lamp", (0, 0, -1), lamp=k)
        for s in (0, 1):
            plane(b, base + s * side * wd, ax * length, (0, 0, ht), step, "lamp", side * (2 * s - 1), lamp=k)
        for s in (0, 1):
            plane(b, base + s * ax * length, side * wd, (0, 0, ht), step, "lamp", ax * (2 * s - 1), lamp=k)
