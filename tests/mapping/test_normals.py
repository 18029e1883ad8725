"""The degeneracy measure's numba normals against their numpy reference."""

from __future__ import annotations

import numpy as np

from mapping.degeneracy import scan_constraints, surface_normals, surface_normals_reference


def _corridor(rng: np.random.Generator) -> np.ndarray:
    """Walls, a floor, one far line (no surface) and loose points (no full neighbourhood), with range noise."""
    n = 1500
    x = rng.uniform(-6, 6, n)
    walls = np.c_[x, np.where(rng.random(n) < 0.5, -1.2, 1.2), rng.uniform(-1, 1.4, n)]
    floor = np.c_[rng.uniform(-6, 6, 600), rng.uniform(-1.2, 1.2, 600), np.full(600, -1.05)]
    line = np.c_[np.linspace(6, 12, 200), np.zeros(200), np.full(200, -1.05)]
    loose = rng.uniform(-30, 30, (100, 3))
    p = np.concatenate([walls, floor, line, loose])
    return p + rng.normal(0, 0.005, p.shape)


def test_numba_normals_match_the_numpy_reference():
    p = _corridor(np.random.default_rng(4))
    normals, index = surface_normals(p)
    ref_normals, ref_index = surface_normals_reference(p)
    assert np.array_equal(index, ref_index)
    assert 1500 < len(index) < len(p) - 250  # the line and the loose points have none
    assert np.abs(np.abs((normals * ref_normals).sum(1)) - 1).max() < 1e-9  # the same axis, up to sign


def test_a_corridor_leaves_its_axis_open_and_holds_across():
    weak = scan_constraints(_corridor(np.random.default_rng(5))).degenerate
    assert np.abs(weak[0]).max() > 0.99  # along the corridor
    assert np.abs(weak[1]).max() < 0.1  # the walls hold across it
