"""The alignment score's numba kernels (`calib.edges_kernels`) against their NumPy/OpenCV reference
(`calib.edges.terms_numpy`): the same samples, the same counts, the same measures to rounding, on the real
PJLab frames, through both lens models, with and without occlusion masks, one view and several."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from calib.edges import View, _near_view, _sample, image_levels, lidar_points, perturb, terms, terms_numpy
from calib.rig import rig_from_dict
from replay.bench_calib import PJLAB, pjlab_rig
from replay.pointclouds import read_scan


@pytest.fixture(scope="module")
def pjlab(shared_data):
    """Per frame: its view (the points near the image), its camera and the published T."""
    out = {}
    for name in ("ours_3", "ours_2"):
        folder = shared_data / "lidar_camera_pjlab" / name
        rig, t = pjlab_rig(folder)
        cam = rig_from_dict(rig).cameras[0]
        scan = read_scan(folder / "calib.pcd")
        view = View(lidar_points(scan.xyz, scan.ring, scan.azimuth, scan.intensity),
                    image_levels(cv2.imread(str(folder / PJLAB[name]))))
        out[name] = (_near_view(view, t, cam), cam, t)
    return out


def _agree(views, cam, t, level):
    a, b = terms(views, t, cam, level), terms_numpy(views, t, cam, level)
    assert (a.points, a.edge_points, a.intensity_edge_points) == (b.points, b.edge_points, b.intensity_edge_points)
    for name in ("mi", "edge", "intensity_edge"):
        assert getattr(a, name) == pytest.approx(getattr(b, name), rel=1e-11, abs=1e-14), name
    return a


def test_samples_are_opencvs_remap_exactly():
    from calib.edges_kernels import _remap

    rng = np.random.default_rng(1)
    img = cv2.GaussianBlur(rng.random((90, 120)).astype(np.float32) * 255, (0, 0), 2)
    uv = np.column_stack([rng.uniform(0, 119, 3000), rng.uniform(0, 89, 3000)])
    uv[:8] = [[119, 89], [0, 0], [118.99, 5], [3.015625, 4.03125], [119, 3], [2, 89], [0.5, 0.5], [1e-7, 88.9999]]
    ours = np.array([_remap(img, u, v) for u, v in uv], np.float32)
    np.testing.assert_array_equal(ours, _sample(img, uv))


@pytest.mark.parametrize("name", ["ours_3", "ours_2"])
def test_the_kernels_score_as_the_reference_does(pjlab, name):
    """Thirty T up to a few degrees and decimetres off, every level, a random occlusion mask on a third."""
    view, cam, t = pjlab[name]
    rng = np.random.default_rng(4)
    seen = []
    for trial in range(30):
        moved = perturb(t, np.concatenate([rng.normal(0, 1.5, 3), rng.normal(0, 6, 3)]))
        view.visible = rng.random(len(view.points)) > 0.2 if trial % 3 == 0 else None
        seen.append(_agree([view], cam, moved, trial % 4).points)
    view.visible = None
    assert min(seen) > 1000  # the comparisons had points to compare
    away = perturb(t, np.array([0.0, 180.0, 0.0, 0.0, 0.0, 0.0]))  # the camera turned round: nothing in view
    assert _agree([view], cam, away, 3).points == 0


def test_a_fisheye_lens_and_several_views_score_as_the_reference_does(pjlab):
    """ours_3's points through a fisheye lens of the same size, and both frames' views scored together."""
    view, cam, t = pjlab["ours_3"]
    fisheye = replace(cam, model="fisheye", D=np.array([0.08, -0.02, 0.004, -0.001]),
                      K=np.array([[700.0, 0, 960], [0, 700, 600], [0, 0, 1]]))
    rng = np.random.default_rng(5)
    for level in range(4):
        assert _agree([view], fisheye, perturb(t, rng.normal(0, 1.0, 6)), level).points > 1000
    other, _cam2, _t2 = pjlab["ours_2"]
    both = [view, View(other.points, other.levels, rng.random(len(other.points)) > 0.5)]
    for level in range(4):
        found = _agree(both, cam, perturb(t, rng.normal(0, 0.5, 6)), level)
        assert found.points > terms([view], t, cam, level).points  # the second view's points count too
