"""The coloured map: a voxel grid over the world, each voxel holding a robust colour of what was seen in it.

Per voxel: the mean position of its points, a weighted mean colour in linear light (weights: fusion's view
quality of each point), its spread, and votes for the camera that contributed most. A sample far from a
voxel's colour so far (once it has a few) is rejected, not averaged in: a moving person, a reflection or
a mis-synchronised frame leaves the wall's colour alone. Memory grows with the voxels, not with time: a
long recording over the same place adds nothing, and `max_voxels` caps the total.

The update is a numba hash table (open addressing on packed voxel indices), the natural loop form of a
hash map; `update_numpy` is its reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from calib.camera import LUMA, srgb_decode, srgb_encode

MAX_CAMERAS = 8
MIN_SAMPLES_TO_REJECT = 3
REJECT_FLOOR = 0.08  # linear luminance: a sample this far from the voxel's mean is never an outlier
REJECT_SIGMA = 3.0
_BITS = 21
_OFFSET = 1 << (_BITS - 1)


_LINEAR = srgb_decode(np.arange(256) / 255.0).astype(np.float32)  # 8-bit sRGB → linear, by table


def pack_keys(ijk: np.ndarray) -> np.ndarray:
    """Voxel indices (N, 3) (±1 M voxels each way) → one int64 each."""
    v = (np.asarray(ijk, np.int64) + _OFFSET) & ((1 << _BITS) - 1)
    return (v[:, 0] << (2 * _BITS)) | (v[:, 1] << _BITS) | v[:, 2]


@dataclass
class MapPoints:
    xyz: np.ndarray  # (M, 3) float32: mean position of each voxel's points
    rgb: np.ndarray  # (M, 3) uint8 sRGB ((0, 0, 0) where never coloured)
    coloured: np.ndarray  # (M,) bool
    camera: np.ndarray  # (M,) int8: the camera that contributed most (−1: none)
    count: np.ndarray  # (M,) int32 points seen in the voxel


class ColourMap:
    def __init__(self, voxel_size_m: float = 0.05, max_voxels: int = 20_000_000, capacity: int = 1 << 16) -> None:
        self.voxel = float(voxel_size_m)
        self.max_voxels = int(max_voxels)
        self.size = 0
        self.rejected = 0  # samples taken for outliers
        self.dropped = 0  # points of new voxels past max_voxels
        self._table = np.full(_pow2(capacity * 2), -1, np.int64)
        self._alloc(capacity)

    def _alloc(self, capacity: int) -> None:
        old = getattr(self, "_keys", None)
        n = self.size
        fields = {"_keys": (np.int64, ()), "_count": (np.int32, ()), "_wsum": (np.float64, ()),
                  "_pos": (np.float64, (3,)), "_rgb": (np.float64, (3,)), "_sq": (np.float64, ()),
                  "_votes": (np.float32, (MAX_CAMERAS,))}
        for name, (dtype, shape) in fields.items():
            arr = np.zeros((capacity, *shape), dtype)
            if old is not None:
                arr[:n] = getattr(self, name)[:n]
            setattr(self, name, arr)

    def _grow(self, incoming: int) -> None:
        need = self.size + incoming
        if need > len(self._keys):
            self._alloc(_pow2(need * 2))
        if need * 2 > len(self._table):
            self._table = np.full(_pow2(need * 4), -1, np.int64)
            _rehash(self._table, self._keys, self.size)

    def update(self, world: np.ndarray, rgb: np.ndarray, coloured: np.ndarray, camera: np.ndarray,
               weight: np.ndarray | None = None, backend: str = "numba") -> None:
        """Add one rotation: world points (N, 3), their sRGB colours (N, 3) uint8, which are coloured, the
        camera of each (−1 none) and a view-quality weight each (default 1)."""
        n = len(world)
        if n == 0:
            return
        weight = np.ones(n, np.float32) if weight is None else np.asarray(weight, np.float32)
        keys = pack_keys(np.floor(np.asarray(world, np.float64) / self.voxel).astype(np.int64))
        linear = _LINEAR[np.asarray(rgb, np.uint8)]
        room = max(self.max_voxels - self.size, 0)
        self._grow(min(n, room))
        if backend == "numba":
            state = np.array([self.size, 0, 0], np.int64)
            _update(self._table, self._keys, self._count, self._wsum, self._pos, self._rgb, self._sq, self._votes,
                    state, keys, np.asarray(world, np.float64), linear, np.asarray(coloured, np.bool_),
                    np.asarray(camera, np.int64), weight, room)
            self.size, self.rejected, self.dropped = int(state[0]), self.rejected + int(state[1]), \
                self.dropped + int(state[2])
        else:
            update_numpy(self, keys, np.asarray(world, np.float64), linear, np.asarray(coloured, bool),
                         np.asarray(camera, np.int64), weight, room)

    def points(self) -> MapPoints:
        n = self.size
        count = self._count[:n]
        wsum = self._wsum[:n]
        coloured = wsum > 0
        linear = self._rgb[:n] / np.where(coloured, wsum, 1.0)[:, None]
        rgb = np.where(coloured[:, None], np.rint(srgb_encode(linear) * 255), 0).astype(np.uint8)
        votes = self._votes[:n]
        camera = np.where(votes.max(1) > 0, votes.argmax(1), -1).astype(np.int8)
        xyz = (self._pos[:n] / np.maximum(count, 1)[:, None]).astype(np.float32)
        return MapPoints(xyz, rgb, coloured, camera, count.copy())

    @property
    def nbytes(self) -> int:
        return sum(getattr(self, f).nbytes for f in ("_keys", "_count", "_wsum", "_pos", "_rgb", "_sq", "_votes",
                                                     "_table"))


def _pow2(n: int) -> int:
    return 1 << max(int(n - 1).bit_length(), 4)


@njit(cache=True, nogil=True)
def _mix(key):
    """splitmix64's finaliser: every bit of the packed (x, y, z) reaches the low bits the table uses."""
    z = np.uint64(key)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return np.int64(z >> np.uint64(1))


@njit(cache=True, nogil=True)
def _slot(table, keys, key):
    mask = table.shape[0] - 1
    h = _mix(key) & mask
    while True:
        i = table[h]
        if i < 0 or keys[i] == key:
            return h
        h = (h + 1) & mask


@njit(cache=True, nogil=True)
def _rehash(table, keys, size):
    for i in range(size):
        table[_slot(table, keys, keys[i])] = i


@njit(cache=True, nogil=True)
def _luma(r, g, b):
    return 0.2126 * r + 0.7152 * g + 0.0722 * b


@njit(cache=True, nogil=True)
def _update(table, keys, count, wsum, pos, rgb, sq, votes, state, new_keys, world, linear, coloured, camera,
            weight, room):
    """Two passes: decide each sample against the voxel's colour before this rotation, then accumulate."""
    n = new_keys.shape[0]
    index = np.empty(n, np.int64)
    accept = np.empty(n, np.bool_)
    size = state[0]
    added = 0
    for p in range(n):  # find or insert every voxel; judge samples against the stats before this rotation
        h = _slot(table, keys, new_keys[p])
        i = table[h]
        if i < 0:
            if added >= room:
                index[p] = -1
                state[2] += 1
                accept[p] = False
                continue
            i = size
            table[h] = i
            keys[i] = new_keys[p]
            size += 1
            added += 1
            fresh = True
        else:
            fresh = i >= state[0]
        index[p] = i
        accept[p] = coloured[p]
        if coloured[p] and not fresh and count[i] >= 0 and wsum[i] > 0:
            samples = votes[i].sum()
            if samples >= MIN_SAMPLES_TO_REJECT:
                w = wsum[i]
                mean = _luma(rgb[i, 0], rgb[i, 1], rgb[i, 2]) / w
                var = max(sq[i] / w - mean * mean, 0.0)
                dev = abs(_luma(linear[p, 0], linear[p, 1], linear[p, 2]) - mean)
                if dev > max(REJECT_FLOOR, REJECT_SIGMA * np.sqrt(var)):
                    accept[p] = False
                    state[1] += 1
    state[0] = size
    for p in range(n):
        i = index[p]
        if i < 0:
            continue
        count[i] += 1
        pos[i, 0] += world[p, 0]
        pos[i, 1] += world[p, 1]
        pos[i, 2] += world[p, 2]
        if accept[p]:
            w = weight[p]
            wsum[i] += w
            rgb[i, 0] += w * linear[p, 0]
            rgb[i, 1] += w * linear[p, 1]
            rgb[i, 2] += w * linear[p, 2]
            y = _luma(linear[p, 0], linear[p, 1], linear[p, 2])
            sq[i] += w * y * y
            c = camera[p]
            if 0 <= c < votes.shape[1]:
                votes[i, c] += 1.0


def update_numpy(m: ColourMap, keys: np.ndarray, world: np.ndarray, linear: np.ndarray, coloured: np.ndarray,
                 camera: np.ndarray, weight: np.ndarray, room: int) -> None:
    """The reference of `_update` (sorted keys and np.unique instead of a hash table)."""
    n0 = m.size
    known = {int(k): i for i, k in enumerate(m._keys[:n0])}
    index = np.full(len(keys), -1, np.int64)
    added = 0
    for p, k in enumerate(keys.tolist()):  # the reference may loop: it is for tests only
        i = known.get(k)
        if i is None:
            if added >= room:
                m.dropped += 1
                continue
            i = n0 + added
            known[k] = i
            m._keys[i] = k
            added += 1
        index[p] = i
    m.size = n0 + added
    ok = index >= 0
    idx = index[ok]
    old = idx < n0
    w_old = m._wsum[idx]
    samples = m._votes[idx].sum(1)
    luma = linear[ok] @ LUMA
    mean = (m._rgb[idx] @ LUMA) / np.where(w_old > 0, w_old, 1.0)
    var = np.maximum(m._sq[idx] / np.where(w_old > 0, w_old, 1.0) - mean * mean, 0.0)
    judge = coloured[ok] & old & (w_old > 0) & (samples >= MIN_SAMPLES_TO_REJECT)
    outlier = judge & (np.abs(luma - mean) > np.maximum(REJECT_FLOOR, REJECT_SIGMA * np.sqrt(var)))
    m.rejected += int(outlier.sum())
    accept = coloured[ok] & ~outlier
    np.add.at(m._count, idx, 1)
    np.add.at(m._pos, idx, world[ok])
    w = weight[ok] * accept
    np.add.at(m._wsum, idx, w)
    np.add.at(m._rgb, idx, w[:, None] * linear[ok])
    np.add.at(m._sq, idx, w * luma * luma)
    cam = camera[ok]
    vote = accept & (cam >= 0) & (cam < MAX_CAMERAS)
    np.add.at(m._votes, (idx[vote], cam[vote]), 1.0)
