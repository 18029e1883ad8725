"""Fast rendering of a moving camera: exact albedo samples rendered once on a key canvas, reused by warping.

Ray casting every pixel and evaluating the procedural textures costs about a second per 1280×720 frame, so a
moving rig would take hours. Between nearby poses almost every surface point a camera sees was already seen,
so this renderer keeps, per camera, a *key*: a pinhole canvas around the camera's pose at some moment, larger
than the image on every side, whose pixels hold exact albedo samples (ray cast from the key pose) and the
textured-plane id they hit. Canvas tiles are rendered only when a frame needs them. A frame is then made by:

1. casting a coarse grid of rays (every 8 px) from the frame's pose: exact distance and plane at the grid
   points; a cell whose four corners hit the same plane is planar, so the image → canvas mapping inside it is
   smooth and its bilinear interpolation from the corners is accurate to a small fraction of a pixel;
2. sampling the canvas (bicubic) through that mapping, keeping a pixel only where the canvas saw the same
   plane there (so a surface hidden from the key pose is never painted with its occluder's colour) and the
   canvas is not coarser than the image (at most 1/0.75 magnification);
3. casting every pixel of the other cells (object outlines, corners of the corridor) exactly, sampling
   the canvas at their exact points the same way;
4. evaluating the textures directly for what is left (surfaces the key pose could not see).

With a `shade` function (the field profile's lamps), each frame's light is evaluated exactly at the coarse
grid and at every pixel of step 3, and interpolated inside the planar cells (light is smooth within a
surface; a shadow edge crossing a cell comes out a few pixels soft) — step 3's pixels take the headlamp's
shadow from the grid too, interpolated, instead of a shadow ray each; keys hold albedo only, since the
headlamp moves with the camera.

A new key starts when the camera has moved or turned too far from the current one, or when too much of a
frame had to be evaluated directly. Samples are point samples of the albedo like the exact renderer's, read
through one bicubic interpolation (never warped twice), so warped frames are nearly as detailed as exact ones
(variance of the Laplacian within ~10 %), well within the motion blur every moving frame gets on top.
Field cameras' canvases are 0.7 times as dense as their images (a 1.4 px canvas sample under a
motion blur of several pixels), which halves the texture work.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from calib.camera import undistort

from .scene import Scene

CELL_PX = 8
TILE_PX = 32
CANVAS_MARGIN_PX = (640, 360)
MAX_KEYS = 3
NEW_KEY_CELLS = 0.02  # share of planar cells no key samples well enough that starts a new key
FIELD_NEW_KEY_CELLS = 0.06
FIELD_CANVAS_DENSITY = 0.7  # canvas pixels per image pixel at the key pose, field cameras
NEW_KEY_DIRECT = 0.03  # share of the last frame's pixels evaluated directly that starts a new key
MIN_CANVAS_SAMPLING = 0.6  # canvas pixels per image pixel; below this the key would blur the frame
MAX_CANVAS_SAMPLING = 4.0  # above this (the surface is much further away than from the key) a newer key serves
NEW_KEY_SAMPLING = 1.6  # median canvas pixels per image pixel of the newest key that starts a new key: new
#                         surfaces entering the view would otherwise be rendered far denser than needed
_ROW = 1024  # cv2.remap wants 2-D maps: long pixel lists are folded into rows of this length
REUSE_DISTANCE_RATIO = 1.1  # an older key may fill a new key's pixel if it saw the point from no further away


@dataclass
class WarpedRender:
    linear: np.ndarray  # (H, W, 3) float32 albedo seen through the lens (before the PSF)
    depth: np.ndarray  # (H, W) float32 distance along each pixel's ray (inf = nothing)
    grid_points: np.ndarray  # (gh, gw, 3) world points hit by the coarse rays (NaN = nothing)
    direct_fraction: float  # share of pixels whose albedo was evaluated directly
    new_key: bool
    irradiance: np.ndarray | None = None  # (H, W, 3) float32 light at each pixel (with `shade`)
    share: np.ndarray | None = None  # (H, W) float32 share of it that flickers (with `shade`)


Shade = Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray]]  # (points, prim, bary[, visibility])


def remap_points(src: np.ndarray, x: np.ndarray, y: np.ndarray, interpolation: int) -> np.ndarray:
    """`src` sampled at the N points (x, y), through cv2.remap (maps folded into rows)."""
    n = len(x)
    rows = max(1, -(-n // _ROW))
    mx = np.full(rows * _ROW, -10.0, np.float32)
    my = np.full(rows * _ROW, -10.0, np.float32)
    mx[:n], my[:n] = x, y
    out = cv2.remap(src, mx.reshape(rows, _ROW), my.reshape(rows, _ROW), interpolation,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=-2.0)
    return out.reshape((rows * _ROW,) + src.shape[2:])[:n]


class _Key:
    """A canvas of exact samples around one camera pose (the camera's own projection, extended), stored as
    rows [slot·H, (slot+1)·H) of the renderer's atlas so one remap samples every key."""

    def __init__(self, world_T_cam: np.ndarray, slot: int, tiles: tuple[int, int]) -> None:
        self.world_T_cam = world_T_cam
        self.cam_T_world = np.linalg.inv(world_T_cam)
        self.slot = slot
        self.done = np.zeros(tiles, bool)


class WarpRenderer:
    """The warping renderer of one camera (its state: up to MAX_KEYS keys, oldest first)."""

    def __init__(self, width: int, height: int, k: np.ndarray, d: np.ndarray, rays: np.ndarray, scene: Scene,
                 interpolation: int = cv2.INTER_CUBIC, kernels: bool = False) -> None:
        self.width, self.height = width, height
        self.interpolation = interpolation  # how canvas samples are read (bilinear: faster, a little softer)
        self.kernels = kernels  # upsample with warp_kernels (field cameras) instead of cv2.remap
        # field cameras start new keys later: the cells no key serves are cast one pixel at a time meanwhile
        self.new_key_cells = FIELD_NEW_KEY_CELLS if kernels else NEW_KEY_CELLS
        self.scene = scene
        self.rays = rays.reshape(-1, 3)
        gx = np.arange(0, width + CELL_PX, CELL_PX, dtype=np.float64)
        gy = np.arange(0, height + CELL_PX, CELL_PX, dtype=np.float64)
        self.grid_shape = (len(gy), len(gx))
        self.grid_cell = CELL_PX
        u, v = np.meshgrid(gx, gy)
        xy = undistort(np.stack([u.ravel(), v.ravel()], 1), k, d)
        g = np.concatenate([xy, np.ones((len(xy), 1))], 1)
        self.grid_rays = (g / np.linalg.norm(g, axis=1, keepdims=True)).astype(np.float32)
        px, py = np.meshgrid(np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32))
        self.pixel_x, self.pixel_y = px, py
        self.grid_map_x, self.grid_map_y = px / CELL_PX, py / CELL_PX  # pixel → coarse-grid coordinates
        # pixel → its cell's 2×2 block of corner values (see render, step 2)
        # (fixed-point maps: every fraction here is a multiple of 1/8, which OpenCV's 1/32 steps hold exactly)
        self.block_maps = cv2.convertMaps(2 * (px // CELL_PX) + (px % CELL_PX) / CELL_PX,
                                          2 * (py // CELL_PX) + (py % CELL_PX) / CELL_PX, cv2.CV_16SC2)
        self.grid_maps = cv2.convertMaps(self.grid_map_x, self.grid_map_y, cv2.CV_16SC2)
        self.cells = ((height + CELL_PX - 1) // CELL_PX, (width + CELL_PX - 1) // CELL_PX)
        mx, my = CANVAS_MARGIN_PX
        # field cameras sample their canvases more coarsely than the image (their moving frames are blurred
        # by several pixels anyway): fewer texture evaluations per key
        self.density = FIELD_CANVAS_DENSITY if kernels else 1.0
        dens = self.density
        self.canvas_shape = (int(np.ceil((height + 2 * my) * dens)), int(np.ceil((width + 2 * mx) * dens)))
        self.min_sampling, self.max_sampling = MIN_CANVAS_SAMPLING * dens, MAX_CANVAS_SAMPLING * dens
        self.new_key_sampling = NEW_KEY_SAMPLING * dens
        self.canvas_tiles = (-(-self.canvas_shape[0] // TILE_PX), -(-self.canvas_shape[1] // TILE_PX))
        if kernels:
            self.fx, self.fy = float(k[0, 0]) * dens, float(k[1, 1]) * dens
            self.cx, self.cy = (float(k[0, 2]) + mx) * dens, (float(k[1, 2]) + my) * dens
        else:
            self.fx, self.fy = float(k[0, 0]), float(k[1, 1])
            self.cx, self.cy = float(k[0, 2]) + mx, float(k[1, 2]) + my
        self.theta, self.radius = self._canvas_radial(width, height, k, d)
        ch, cw = self.canvas_shape
        self.atlas_albedo = np.zeros((MAX_KEYS * ch, cw, 3), np.float32)
        self.atlas_plane = np.full((MAX_KEYS * ch, cw), -2.0, np.float32)  # -2 not rendered, -1 nothing hit
        self.keys: list[_Key] = []
        self.last_direct = 0.0
        self.keys_made = 0
        self.tiles_rendered = 0
        self.tiles_reused_px = 0  # canvas pixels a new key took from an older one (field cameras)
        self._rays: np.ndarray | None = None

    @staticmethod
    def _canvas_radial(width: int, height: int, k: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The canvas's radial projection, as a table: angle off the axis → normalised radius. Inside the image
        it is the lens's own radial distortion, so a key samples as densely as the camera; beyond the image
        corners it goes on linearly in angle (a pinhole canvas would sample the margins far too densely)."""
        corners = np.array([[0, 0], [width - 1, 0], [0, height - 1], [width - 1, height - 1]], np.float64)
        edge = np.arctan(np.hypot(*undistort(corners, k, d).T).max()) + np.deg2rad(2.0)
        theta = np.linspace(0.0, np.deg2rad(89.0), 4000)
        r = np.tan(np.minimum(theta, edge))
        dd = np.zeros(5)
        dd[:min(5, len(d))] = np.asarray(d, np.float64)[:5]
        r2 = r * r
        g = r * (1 + dd[0] * r2 + dd[1] * r2 * r2 + dd[4] * r2 ** 3)
        slope = np.gradient(g, theta)[np.searchsorted(theta, edge) - 1]
        g = np.where(theta <= edge, g, g[np.searchsorted(theta, edge) - 1] + slope * (theta - edge))
        if np.any(np.diff(g) <= 0):
            raise ValueError("lens distortion folds over inside the warping canvas")
        return theta, g

    # ------------------------------------------------------------------ keys and canvas tiles
    def _new_key(self, world_T_cam: np.ndarray) -> None:
        used = {k.slot for k in self.keys}
        if len(self.keys) == MAX_KEYS:
            used.discard(self.keys.pop(0).slot)
        slot = min(set(range(MAX_KEYS)) - used)
        ch = self.canvas_shape[0]
        self.atlas_albedo[slot * ch:(slot + 1) * ch] = 0.0
        self.atlas_plane[slot * ch:(slot + 1) * ch] = -2.0
        self.keys.append(_Key(world_T_cam, slot, self.canvas_tiles))
        self.keys_made += 1

    def _to_canvas(self, key: _Key, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World points (N, 3) → a key's canvas coordinates, and whether they land well inside it."""
        p = points @ key.cam_T_world[:3, :3].T + key.cam_T_world[:3, 3]
        rho = np.hypot(p[:, 0], p[:, 1])
        theta = np.arctan2(rho, p[:, 2])
        front = (theta < self.theta[-1]) & (np.linalg.norm(p, axis=1) > 0.05)
        scale = np.interp(theta, self.theta, self.radius) / np.maximum(rho, 1e-12)
        x = np.where(front, self.fx * p[:, 0] * scale + self.cx, -1e4)
        y = np.where(front, self.fy * p[:, 1] * scale + self.cy, -1e4)
        h, w = self.canvas_shape
        inside = front & (x >= 2) & (x < w - 3) & (y >= 2) & (y < h - 3)
        return x, y, inside

    def _ensure_tiles(self, key: _Key, x0: np.ndarray, y0: np.ndarray, x1: np.ndarray, y1: np.ndarray) -> None:
        """Render every tile of a key's canvas touched by the boxes [x0, x1] × [y0, y1]."""
        if len(x0) == 0:
            return
        ty_n, tx_n = self.canvas_tiles
        tx0 = np.clip(np.floor(x0 / TILE_PX), 0, tx_n - 1).astype(np.int64)
        tx1 = np.clip(np.floor(x1 / TILE_PX), 0, tx_n - 1).astype(np.int64)
        ty0 = np.clip(np.floor(y0 / TILE_PX), 0, ty_n - 1).astype(np.int64)
        ty1 = np.clip(np.floor(y1 / TILE_PX), 0, ty_n - 1).astype(np.int64)
        wanted = np.zeros(self.canvas_tiles, bool)
        for dy in range(int((ty1 - ty0).max()) + 1):
            for dx in range(int((tx1 - tx0).max()) + 1):
                wanted[np.minimum(ty0 + dy, ty1), np.minimum(tx0 + dx, tx1)] = True
        todo = np.argwhere(wanted & ~key.done)
        if len(todo) == 0:
            return
        r = np.arange(TILE_PX)
        ii = (todo[:, 1, None, None] * TILE_PX + r[None, None, :]).repeat(TILE_PX, 1)
        jj = (todo[:, 0, None, None] * TILE_PX + r[None, :, None]).repeat(TILE_PX, 2)
        h, w = self.canvas_shape
        keep = (ii < w) & (jj < h)
        ii, jj = ii[keep], jj[keep]
        if self.kernels:
            self._render_tiles_reusing(key, ii, jj)
            key.done[todo[:, 0], todo[:, 1]] = True
            self.tiles_rendered += len(todo)
            return
        a, b = (ii - self.cx) / self.fx, (jj - self.cy) / self.fy
        rho = np.hypot(a, b)
        theta = np.interp(rho, self.radius, self.theta)
        s = np.sin(theta) / np.maximum(rho, 1e-12)
        cam = np.stack([a * s, b * s, np.cos(theta)], 1)
        d = (cam @ key.world_T_cam[:3, :3].T).astype(np.float32)
        origin = key.world_T_cam[:3, 3].astype(np.float32)
        hits = self.scene.cast(origin, d)
        t = np.where(hits.hit, hits.t, 0.0)
        rows = jj + key.slot * h
        self.atlas_albedo[rows, ii] = self.scene.albedo(origin + t[:, None] * d, hits.prim)
        self.atlas_plane[rows, ii] = self.scene.plane_id(hits.prim)
        key.done[todo[:, 0], todo[:, 1]] = True
        self.tiles_rendered += len(todo)

    def _canvas_rays(self) -> np.ndarray:
        """(canvas h, canvas w, 3) float32 unit rays of the canvas in its key's camera frame (every key's)."""
        if self._rays is None:
            h, w = self.canvas_shape
            jj, ii = np.mgrid[0:h, 0:w].astype(np.float64)
            a, b = (ii - self.cx) / self.fx, (jj - self.cy) / self.fy
            rho = np.hypot(a, b)
            theta = np.interp(rho, self.radius, self.theta)
            s = np.sin(theta) / np.maximum(rho, 1e-12)
            self._rays = np.stack([a * s, b * s, np.cos(theta)], -1).astype(np.float32)
        return self._rays

    def _render_tiles_reusing(self, key: _Key, ii: np.ndarray, jj: np.ndarray) -> None:
        """Fill canvas pixels (ii, jj) of a new key (field cameras): cast them, then take each point's albedo
        from an older key that saw it at least as finely (the same surface at all four bilinear taps), and
        evaluate the textures only for the rest. Receding and sideways cameras so skip most texture work."""
        h = self.canvas_shape[0]
        d = self._canvas_rays()[jj, ii] @ key.world_T_cam[:3, :3].T.astype(np.float32)
        origin = key.world_T_cam[:3, 3].astype(np.float32)
        hits = self.scene.cast(origin, d)
        t = np.where(hits.hit, hits.t, 0.0)
        pts = origin + t[:, None] * d
        plane = self.scene.plane_id(hits.prim)
        albedo = np.zeros((len(ii), 3), np.float32)
        todo = np.flatnonzero(hits.hit)
        here = np.linalg.norm(pts[todo] - origin, axis=1)
        for old in reversed([k for k in self.keys if k is not key]):
            if len(todo) == 0:
                break
            o = old.world_T_cam[:3, 3]
            denser = np.flatnonzero(np.linalg.norm(pts[todo] - o, axis=1) <= REUSE_DISTANCE_RATIO * here)
            cand = todo[denser]  # only these are projected: most points a new key needs were seen from further
            x, y, inside = self._to_canvas(old, pts[cand].astype(np.float64))
            yy = y + old.slot * h
            for dx, dy in ((-0.5, -0.5), (0.5, -0.5), (-0.5, 0.5), (0.5, 0.5)):
                inside &= remap_points(self.atlas_plane, x + dx, yy + dy, cv2.INTER_NEAREST) == plane[cand]
            albedo[cand[inside]] = remap_points(self.atlas_albedo, x[inside], yy[inside], cv2.INTER_LINEAR)
            ok = np.zeros(len(todo), bool)
            ok[denser[inside]] = True
            todo, here = todo[~ok], here[~ok]
            self.tiles_reused_px += int(ok.sum())
        if len(todo):
            albedo[todo] = self.scene.albedo(pts[todo], hits.prim[todo])
        rows = jj + key.slot * h
        self.atlas_albedo[rows, ii] = albedo
        self.atlas_plane[rows, ii] = plane

    # ------------------------------------------------------------------ frames
    def _grid_in_key(self, key: _Key, points: np.ndarray, planar: np.ndarray):
        """A key's canvas coordinates of the coarse grid and the planar cells it samples well."""
        x, y, inside = self._to_canvas(key, points)
        gs = self.grid_shape
        X, Y, IN = x.reshape(gs), y.reshape(gs), inside.reshape(gs)
        sx = np.hypot(X[:-1, 1:] - X[:-1, :-1], Y[:-1, 1:] - Y[:-1, :-1]) / CELL_PX
        sy = np.hypot(X[1:, :-1] - X[:-1, :-1], Y[1:, :-1] - Y[:-1, :-1]) / CELL_PX
        good = IN[:-1, :-1] & IN[1:, :-1] & IN[:-1, 1:] & IN[1:, 1:]
        density = np.sqrt(sx * sy)
        good &= (np.minimum(sx, sy) >= self.min_sampling) & (np.maximum(sx, sy) <= self.max_sampling)
        ch, cw = self.cells
        good = good[:ch, :cw] & planar
        sampling = float(np.median(density[:ch, :cw][good])) if good.any() else 0.0
        return X, Y, good, sampling

    def render(self, world_T_cam: np.ndarray, shade: Shade | None = None) -> WarpedRender:
        """The frame at `world_T_cam`; `shade(points, prim, barycentrics[, visibility])` → (irradiance, share,
        visibility) lights it."""
        scene = self.scene
        h, w = self.height, self.width
        ch, cw = self.cells
        rot = world_T_cam[:3, :3].astype(np.float32)
        origin = world_T_cam[:3, 3].astype(np.float32)

        # 1. coarse grid: exact geometry at every 8th pixel; planar cells; which key samples each one well
        gd = self.grid_rays @ rot.T
        gh = scene.cast(origin, gd, bary=shade is not None)
        gs = self.grid_shape
        P = scene.plane_id(gh.prim).reshape(gs)
        gpts = origin + np.where(gh.hit, gh.t, 0.0).astype(np.float32)[:, None] * gd
        same = (P[:-1, :-1] == P[1:, :-1]) & (P[:-1, :-1] == P[:-1, 1:]) & (P[:-1, :-1] == P[1:, 1:])
        planar = (same & (P[:-1, :-1] >= 0))[:ch, :cw]
        in_keys = [self._grid_in_key(k, gpts, planar) for k in self.keys]
        served = np.zeros_like(planar)
        for _, _, good, _ in in_keys:
            served |= good
        unserved = np.count_nonzero(planar & ~served) / planar.size
        new_key = (not self.keys or unserved > self.new_key_cells or self.last_direct > NEW_KEY_DIRECT
                   or in_keys[-1][3] > self.new_key_sampling)
        if new_key:
            self._new_key(world_T_cam)
            in_keys = in_keys[-(MAX_KEYS - 1):] if len(in_keys) >= MAX_KEYS else in_keys
            in_keys.append(self._grid_in_key(self.keys[-1], gpts, planar))

        # 2. planar cells, each from the oldest key that samples it well: one bicubic read of the atlas through
        #    the bilinearly interpolated mapping, kept where that key saw the same plane there. Each cell's own
        #    four corners sit in a 2×2 block of a small texture, so one bilinear remap of it interpolates every
        #    cell from its own key's corners, although neighbouring cells may use different keys
        lin, fine = cv2.INTER_LINEAR, self.interpolation
        canvas_h = self.canvas_shape[0]
        source = np.full((ch, cw), -1, np.int32)
        for i in range(len(self.keys) - 1, -1, -1):  # newest first, so older keys overwrite: oldest wins
            source[in_keys[i][2]] = i
        blocks = np.full((2, 2 * ch, 2 * cw), -1e4, np.float32)
        for i, (key, (X, Y, _good, _)) in enumerate(zip(self.keys, in_keys)):
            mine = source == i
            if not mine.any():
                continue
            quad_x = np.stack([X[:-1, :-1], X[1:, :-1], X[:-1, 1:], X[1:, 1:]])[:, :ch, :cw]
            quad_y = np.stack([Y[:-1, :-1], Y[1:, :-1], Y[:-1, 1:], Y[1:, 1:]])[:, :ch, :cw] + key.slot * canvas_h
            qx, qy = quad_x[:, mine], quad_y[:, mine] - key.slot * canvas_h
            self._ensure_tiles(key, qx.min(0) - 2, qy.min(0) - 2, qx.max(0) + 3, qy.max(0) + 3)
            for c, (dy, dx) in enumerate(((0, 0), (1, 0), (0, 1), (1, 1))):
                blocks[0, dy::2, dx::2][mine] = quad_x[c][mine]
                blocks[1, dy::2, dx::2][mine] = quad_y[c][mine]
        if self.kernels:
            from .warp_kernels import block_bilinear

            map_x, map_y = (block_bilinear(b, CELL_PX, h, w) for b in blocks)
        else:
            map_x, map_y = (cv2.remap(b, *self.block_maps, lin) for b in blocks)
        linear = cv2.remap(self.atlas_albedo, map_x, map_y, fine, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        seen = cv2.remap(self.atlas_plane, map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=-2.0)
        expected = np.where(source >= 0, P[:ch, :cw], -5).astype(np.float32)
        ok = seen == cv2.resize(expected, (cw * CELL_PX, ch * CELL_PX), interpolation=cv2.INTER_NEAREST)[:h, :w]
        gdepth = np.where(gh.hit, gh.t, 0.0).reshape(gs).astype(np.float32)
        irradiance = share = visibility = None
        if self.kernels:
            from .warp_kernels import grid_bilinear

            layers = [gdepth[None]]
            if shade is not None:
                ge, gshare, gvis = shade(gpts, gh.prim, gh.bary)
                layers += [ge.reshape(gs + (3,)).astype(np.float32).transpose(2, 0, 1), gshare.reshape((1,) + gs),
                           gvis.reshape((1,) + gs)]
            up = grid_bilinear(np.ascontiguousarray(np.concatenate(layers, 0), np.float32), CELL_PX, h, w)
            depth = up[0]
            if shade is not None:
                irradiance, share, visibility = np.ascontiguousarray(up[1:4].transpose(1, 2, 0)), up[4], up[5]
        else:
            depth = cv2.remap(gdepth, *self.grid_maps, lin)
            if shade is not None:
                ge, gshare, gvis = shade(gpts, gh.prim, gh.bary)
                irradiance = cv2.remap(ge.reshape(gs + (3,)), *self.grid_maps, lin)
                share = cv2.remap(gshare.reshape(gs), *self.grid_maps, lin)
                visibility = cv2.remap(gvis.reshape(gs), *self.grid_maps, lin)

        # 3. every other pixel (outlines, corners, surfaces a key saw hidden): its exact ray, then the keys in
        #    turn if one saw that point, then the textures themselves
        idx = np.flatnonzero(~ok.reshape(-1))
        flat = linear.reshape(-1, 3)
        direct = 0
        if len(idx):
            d = self.rays[idx] @ rot.T
            hits = scene.cast(origin, d, bary=shade is not None)
            t = np.where(hits.hit, hits.t, 0.0)
            pts = origin + t[:, None] * d
            plane = scene.plane_id(hits.prim)
            if shade is not None:
                pe, pshare, _ = shade(pts, hits.prim, hits.bary, visibility.reshape(-1)[idx])
                irradiance.reshape(-1, 3)[idx] = pe
                share.reshape(-1)[idx] = pshare
            todo = np.flatnonzero(hits.hit)
            for key in reversed(self.keys):  # the newest key saw from nearest
                if len(todo) == 0:
                    break
                x, y, inside = self._to_canvas(key, pts[todo])
                self._ensure_tiles(key, x[inside] - 2, y[inside] - 2, x[inside] + 3, y[inside] + 3)
                yy = y + key.slot * canvas_h
                seen_px = remap_points(self.atlas_plane, x, yy, cv2.INTER_NEAREST)
                got = inside & (seen_px == plane[todo])
                flat[idx[todo[got]]] = remap_points(self.atlas_albedo, x[got], yy[got], fine)
                todo = todo[~got]
            direct = len(todo)
            if direct:
                flat[idx[todo]] = scene.albedo(pts[todo], hits.prim[todo])
            flat[idx[~hits.hit]] = 0.0
            depth.reshape(-1)[idx] = np.where(hits.hit, hits.t, np.inf)
        if fine == cv2.INTER_CUBIC:
            np.maximum(linear, 0.0, out=linear)  # the bicubic kernel's lobes can undershoot a black edge
        self.last_direct = direct / (h * w)
        grid_points = np.where(gh.hit[:, None], gpts, np.nan).reshape(gs + (3,))
        return WarpedRender(linear, depth, grid_points, self.last_direct, new_key, irradiance, share)
