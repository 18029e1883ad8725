"""The voxel colour map: the numba hash table against its numpy reference, robust colours, bounded memory."""

from __future__ import annotations

import numpy as np

from mapping.colour_map import ColourMap


def _rotation(rng: np.random.Generator, n: int = 20_000, spread: float = 3.0):
    xyz = rng.uniform(-spread, spread, (n, 3))
    rgb = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    coloured = rng.random(n) > 0.2
    camera = np.where(coloured, rng.integers(0, 4, n), -1)
    weight = rng.uniform(0.2, 1.0, n).astype(np.float32)
    return xyz, rgb, coloured, camera, weight


def test_numba_update_matches_the_numpy_reference():
    rng = np.random.default_rng(1)
    a, b = ColourMap(0.2), ColourMap(0.2)
    for _ in range(4):
        rot = _rotation(rng)
        a.update(*rot, backend="numba")
        b.update(*rot, backend="numpy")
    assert a.size == b.size and a.rejected == b.rejected > 0
    pa, pb = a.points(), b.points()
    order_a, order_b = np.lexsort(pa.xyz.T), np.lexsort(pb.xyz.T)
    np.testing.assert_allclose(pa.xyz[order_a], pb.xyz[order_b], atol=1e-5)
    assert np.abs(pa.rgb[order_a].astype(int) - pb.rgb[order_b]).max() <= 1
    assert np.array_equal(pa.camera[order_a], pb.camera[order_b])
    assert np.array_equal(pa.count[order_a], pb.count[order_b])


def test_a_passing_person_leaves_the_wall_colour():
    """A wall seen grey many times, then a few dark samples (a person walking through): the outliers are
    rejected and the voxel stays grey; a light change of the wall itself is averaged in."""
    m = ColourMap(0.05)
    wall = np.tile([[1.0, 0.0, 0.0]], (50, 1)) + np.linspace(0, 0.04, 50)[:, None] * [0, 1, 0]
    grey = np.full((50, 3), 128, np.uint8)
    ones = np.ones(50, bool)
    cams = np.zeros(50, np.int64)
    for _ in range(6):
        m.update(wall, grey, ones, cams)
    m.update(wall, np.full((50, 3), 10, np.uint8), ones, cams + 1)  # the person's dark coat
    points = m.points()
    assert m.rejected == 50
    assert np.all(np.abs(points.rgb.astype(int) - 128) <= 1)
    assert np.all(points.camera == 0)
    m.update(wall, np.full((50, 3), 140, np.uint8), ones, cams)  # a little brighter: a real change, kept
    assert m.rejected == 50 and np.all(m.points().rgb > 128)


def test_memory_grows_with_the_place_not_with_time():
    rng = np.random.default_rng(2)
    m = ColourMap(0.1)
    rot = _rotation(rng, spread=1.0)
    m.update(*rot)
    size, nbytes = m.size, m.nbytes
    for _ in range(20):  # the same place again and again
        m.update(*rot)
    assert m.size == size and m.nbytes == nbytes
    capped = ColourMap(0.01, max_voxels=5000)
    capped.update(*_rotation(rng))
    assert capped.size == 5000 and capped.dropped == 15_000
