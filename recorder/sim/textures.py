"""Procedural surface textures, evaluated at 3-D surface points.

Every surface of the simulated scene is planar per triangle, so a texture is a function of two surface
coordinates (u, v) in metres, chosen from the triangle's dominant normal axis. Noise comes from fixed
random lattice tables (a gather instead of a hash: fast enough to texture every camera pixel per frame)
whose period (512 cells) exceeds the scene at every octave, so nothing visibly repeats and SfM is not
fooled by copies. Patterns (block joints, tiles, panels, signs, labels) add the corners SIFT needs.
Albedo is linear reflectance in 0..1, RGB.
"""

from __future__ import annotations

import cv2
import numpy as np

TABLE_SIZE = 512
_REMAP_ROW = 4096
_MASK = TABLE_SIZE - 1


class NoiseTables:
    """Random lattice values for value noise; one table per seed, shared by all materials.

    `fast` (the field profile's scenes) evaluates the noise with numba kernels (`texture_kernels.py`): the
    same lattice and smoothstep, with exact interpolation weights where OpenCV's lookup rounds them to
    1/32, several times faster; the ideal profile keeps the OpenCV lookup, so its images stay as they were."""

    def __init__(self, seed: int, layers: int = 8, fast: bool = False) -> None:
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x7E87]))
        self.tables = rng.random((layers, TABLE_SIZE, TABLE_SIZE), dtype=np.float32)
        # one wrapped row and column more, so the lookup at the last cell interpolates towards the first
        self._padded = [np.pad(t, ((0, 1), (0, 1)), mode="wrap") for t in self.tables]
        self.fast = fast
        self._stack = np.stack(self._padded) if fast else None

    def value(self, u: np.ndarray, v: np.ndarray, cell: float, layer: int) -> np.ndarray:
        """Smooth value noise in 0..1 with lattice spacing `cell` metres.

        Smoothstep interpolation between lattice values, computed as OpenCV's bilinear lookup at coordinates
        whose fractional part has been passed through the smoothstep (a C gather instead of four numpy ones;
        OpenCV resolves the fraction to 1/32, a step far below the texture's contrast)."""
        shape = np.shape(u)
        n = int(np.prod(shape))
        if n == 0:
            return np.zeros(shape, np.float32)
        if self.fast:
            return self._fbm_fast(u, v, (cell,), layer, octave=False)
        cols = _REMAP_ROW if n >= _REMAP_ROW else n
        rows = -(-n // cols)
        maps = []
        for w in (u, v):
            x = np.ravel(w).astype(np.float32, copy=False) * np.float32(1.0 / cell)
            x0 = np.floor(x)
            f = x - x0
            f = f * f * (np.float32(3) - np.float32(2) * f)
            m = np.empty(rows * cols, np.float32)
            m[n:] = 0
            np.mod(x0, np.float32(TABLE_SIZE), out=x0)
            np.add(x0, f, out=m[:n])
            maps.append(m.reshape(rows, cols))
        t = self._padded[layer % len(self.tables)]
        out = cv2.remap(t, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        return out.reshape(-1)[:n].reshape(shape)

    def _fbm_fast(self, u: np.ndarray, v: np.ndarray, cells: tuple[float, ...], layer: int, octave: bool
                  ) -> np.ndarray:
        from .texture_kernels import fbm_kernel

        shape = np.shape(u)
        uu = np.ascontiguousarray(np.ravel(u), np.float32)
        vv = np.ascontiguousarray(np.ravel(v), np.float32)
        inv = np.array([1.0 / c for c in cells], np.float32)
        layers = np.array([(layer + k) % len(self.tables) for k in range(len(cells))], np.int64)
        return fbm_kernel(uu, vv, inv, layers, self._stack, octave).reshape(shape)

    def fbm(self, u: np.ndarray, v: np.ndarray, cells: tuple[float, ...], layer: int) -> np.ndarray:
        """Sum of octaves (coarse to fine, halving weights), centred on 0, roughly in -0.5..0.5."""
        if self.fast and np.size(u):
            return self._fbm_fast(u, v, cells, layer, octave=True)
        out = np.zeros(np.shape(u), dtype=np.float32)
        weight, total = 1.0, 0.0
        for k, cell in enumerate(cells):
            out += np.float32(weight) * (self.value(u, v, cell, layer + k) - np.float32(0.5))
            total += weight
            weight *= 0.6
        return out / np.float32(total) * np.float32(2.0)

    def cell_random(self, i: np.ndarray, j: np.ndarray, layer: int) -> np.ndarray:
        """A random number in 0..1 per integer cell (i, j), for placing signs and labels."""
        t = self.tables[layer % len(self.tables)]
        return t[np.asarray(j, np.int64) & _MASK, np.asarray(i, np.int64) & _MASK]


def _lines(coord: np.ndarray, spacing: float, width: float) -> np.ndarray:
    """1 on joint lines of the given spacing and width (metres), else 0."""
    f = np.mod(coord, np.float32(spacing))
    return ((f < width) | (f > spacing - width)).astype(np.float32)


def _signs(noise: NoiseTables, u: np.ndarray, v: np.ndarray, rgb: np.ndarray, cell: tuple[float, float],
           chance: float, layer: int) -> np.ndarray:
    """Paint rectangular coloured signs (with a dark inner stripe) into some cells of a (cu, cv) grid."""
    cu, cv = cell
    i = np.floor(u / np.float32(cu))
    j = np.floor(v / np.float32(cv))
    lu = u / np.float32(cu) - i
    lv = v / np.float32(cv) - j
    r0 = noise.cell_random(i, j, layer)
    present = r0 < chance
    w = 0.25 + 0.5 * noise.cell_random(i, j, layer + 1)
    h = 0.2 + 0.5 * noise.cell_random(i, j, layer + 2)
    ou = (1 - w) * noise.cell_random(i + 7, j, layer + 1)
    ov = (1 - h) * noise.cell_random(i, j + 7, layer + 2)
    inside = present & (lu > ou) & (lu < ou + w) & (lv > ov) & (lv < ov + h)
    hue = noise.cell_random(i + 3, j + 5, layer + 3)
    palette = np.array(
        [[0.75, 0.12, 0.08], [0.95, 0.75, 0.05], [0.08, 0.35, 0.75], [0.10, 0.55, 0.20],
         [0.90, 0.90, 0.85], [0.85, 0.35, 0.05], [0.45, 0.15, 0.55], [0.05, 0.05, 0.06]],
        dtype=np.float32,
    )
    colour = palette[np.minimum((hue * len(palette)).astype(np.int64), len(palette) - 1)]
    stripe = inside & (np.abs((lv - ov) / h - 0.5) < 0.12) & ((lu - ou) / w > 0.1) & ((lu - ou) / w < 0.9)
    out = np.where(inside[:, None], colour, rgb)
    return np.where(stripe[:, None], np.float32(0.06), out)


def wall(noise: NoiseTables, u: np.ndarray, v: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Painted concrete block wall: running-bond joints, mottling, grime near the floor, signs."""
    row = np.floor(v / np.float32(0.2))
    shifted = u + np.float32(0.2) * np.mod(row, 2)
    joints = np.maximum(_lines(v, 0.2, 0.006), _lines(shifted, 0.4, 0.006))
    mott = noise.fbm(u, v, (0.9, 0.27, 0.08, 0.025), 0)
    block = noise.cell_random(np.floor(shifted / np.float32(0.4)), row, 5) - np.float32(0.5)
    grain = noise.fbm(u, v, (0.011, 0.005), 6)
    pores = (noise.value(u, v, 0.004, 7) > 0.82).astype(np.float32)
    shade = 1 + 0.45 * mott + 0.7 * grain - 0.45 * pores + 0.12 * block - 0.5 * joints
    grime = np.clip(1 - v / np.float32(0.5), 0, 1) * (0.3 + 0.3 * noise.value(u, v, 0.15, 6))
    rgb = base[None, :] * (shade * (1 - grime))[:, None]
    return _signs(noise, u, v, rgb, (1.7, 1.1), 0.35, 2)


def floor(noise: NoiseTables, u: np.ndarray, v: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Concrete floor: coarse stains, fine speckle, saw-cut joints every 1.2 m."""
    stain = noise.fbm(u, v, (1.3, 0.4), 3)
    speck = noise.fbm(u, v, (0.05, 0.016, 0.006), 1)
    joints = np.maximum(_lines(u, 1.2, 0.008), _lines(v, 1.2, 0.008))
    spots = (noise.value(u, v, 0.11, 7) > 0.86).astype(np.float32)
    shade = 1 + 0.6 * stain + 0.9 * speck - 0.5 * joints - 0.35 * spots
    return base[None, :] * np.clip(shade, 0.05, 2)[:, None]


def ceiling(noise: NoiseTables, u: np.ndarray, v: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Suspended ceiling: 0.6 m panels with grid bars, some stained panels, fine fissures."""
    bars = np.maximum(_lines(u, 0.6, 0.015), _lines(v, 0.6, 0.015))
    panel = noise.cell_random(np.floor(u / np.float32(0.6)), np.floor(v / np.float32(0.6)), 4)
    fissure = noise.fbm(u, v, (0.06, 0.02, 0.007), 2)
    shade = 1 + 0.35 * fissure - 0.25 * (panel > 0.8) - 0.55 * bars
    rgb = base[None, :] * shade[:, None]
    return np.where(bars[:, None] > 0, np.array([0.35, 0.36, 0.38], np.float32), rgb)


def painted(noise: NoiseTables, u: np.ndarray, v: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Painted or plastic object: mottled colour, horizontal ribs, scuffs and a printed label."""
    mott = noise.fbm(u, v, (0.3, 0.09, 0.03, 0.008), 4)
    ribs = _lines(v, 0.15, 0.01)
    shade = 1 + 0.5 * mott - 0.3 * ribs
    rgb = base[None, :] * shade[:, None]
    return _signs(noise, u, v, rgb, (0.45, 0.35), 0.5, 3)


def cardboard(noise: NoiseTables, u: np.ndarray, v: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Cardboard: fibre noise, tape strip, printed labels."""
    fibre = noise.fbm(u * 3, v, (0.2, 0.06, 0.02, 0.007), 5)
    tape = (np.abs(np.mod(u, np.float32(0.5)) - 0.25) < 0.03).astype(np.float32)
    rgb = base[None, :] * (1 + 0.5 * fibre)[:, None]
    rgb = np.where(tape[:, None] > 0, np.array([0.72, 0.62, 0.42], np.float32), rgb)
    return _signs(noise, u, v, rgb, (0.3, 0.25), 0.6, 4)


def rock(noise: NoiseTables, u: np.ndarray, v: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Shotcrete over rock (field profile): mottling, grain, cracks, water streaks, rock-bolt plates on a
    1.3 m pattern, a few tags."""
    mott = noise.fbm(u, v, (1.1, 0.3, 0.07), 1)
    grain = noise.fbm(u, v, (0.012, 0.005), 6)
    crack = ((np.abs(noise.fbm(u, v, (0.8, 0.2), 2)) < 0.012) & (noise.value(u, v, 1.7, 3) > 0.6)
             ).astype(np.float32)
    streak = noise.value(u * np.float32(4.0), v * np.float32(0.25), 0.5, 7)
    shade = 1 + 0.55 * mott + 0.6 * grain - 0.55 * crack
    rgb = base[None, :] * (shade * (1 - 0.35 * np.clip(streak - 0.55, 0, 1) * 2.2))[:, None]
    cell = np.float32(1.3)
    i, j = np.floor(u / cell), np.floor(v / cell)
    lu, lv = u / cell - i, v / cell - j
    cu = 0.3 + 0.4 * noise.cell_random(i, j, 5)
    cv = 0.3 + 0.4 * noise.cell_random(i + 11, j, 5)
    du, dv = np.abs(lu - cu), np.abs(lv - cv)
    plate = (du < 0.058) & (dv < 0.058)
    nut = du * du + dv * dv < np.float32(0.016 ** 2)
    rgb = np.where(plate[:, None], np.array([0.30, 0.29, 0.27], np.float32) * (1 + 0.3 * grain)[:, None], rgb)
    rgb = np.where(nut[:, None], np.float32(0.07), rgb)
    return _signs(noise, u, v, rgb, (2.3, 1.7), 0.08, 1)


def lamp(noise: NoiseTables, u: np.ndarray, v: np.ndarray, base: np.ndarray) -> np.ndarray:
    """A lamp's diffuser: white (its glow comes from the lighting)."""
    return np.repeat(base[None, :], len(u), 0)


PATTERNS = {"wall": wall, "floor": floor, "ceiling": ceiling, "painted": painted, "cardboard": cardboard,
            "rock": rock, "lamp": lamp}
