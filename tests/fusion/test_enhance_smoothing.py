"""Temporal smoothing of enhanced frames: less flicker on a still scene, no trail behind a moving object."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fusion.enhance import TemporalSmoother
from fusion.enhance.smoothing import GRID


def _scene(h: int = 180, w: int = 320) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    return np.dstack([60 + 40 * np.sin(xx / 17.0), 80 + 30 * np.cos(yy / 11.0), 70 + 0 * xx]).astype(np.float32)


def test_flicker_on_a_still_dark_scene_drops():
    """An 'enhanced' sequence whose brightness wobbles frame to frame (as a network's answer to noise does)."""
    rng = np.random.default_rng(0)
    base = _scene()
    raw = np.clip(base * 0.1, 0, 255).astype(np.uint8)
    smoother = TemporalSmoother()
    plain, smoothed = [], []
    for _ in range(40):
        wobble = rng.normal(1.0, 0.06) * (1 + 0.04 * rng.standard_normal((1, 1, 3)))
        enhanced = np.clip(base * wobble + rng.normal(0, 2, base.shape), 0, 255).astype(np.uint8)
        noisy_raw = np.clip(raw.astype(np.float32) + rng.normal(0, 0.5, raw.shape), 0, 255).astype(np.uint8)
        plain.append(enhanced.mean())
        smoothed.append(smoother(noisy_raw, enhanced).mean())
    var_plain, var_smoothed = np.var(np.diff(plain)), np.var(np.diff(smoothed))
    print(f"frame-to-frame brightness variance: {var_plain:.3f} plain, {var_smoothed:.3f} smoothed")
    assert var_smoothed < 0.35 * var_plain
    assert abs(np.mean(smoothed[5:]) - np.mean(plain[5:])) < 1.5  # no drift of the level


def test_no_trail_behind_a_moving_object():
    """A bright square crossing a still scene: once it has left a cell, that cell is back at the scene's
    level at once, not after a decay."""
    base = _scene()
    h, w = base.shape[:2]
    smoother = TemporalSmoother()
    still = base.astype(np.uint8)
    out = None
    for k in range(12):
        frame = base.copy()
        x0 = 10 + 25 * k
        if k < 8:
            frame[60:120, x0:x0 + 40] = 250
        img = frame.astype(np.uint8)
        out = smoother(img // 8, img)  # the raw frame is a dark copy: its cells change where the square is
    cell_w, cell_h = w / GRID[0], h / GRID[1]
    behind = out[int(2 * cell_h):int(7 * cell_h), :int(8 * cell_w)].astype(np.float32)
    truth = still[int(2 * cell_h):int(7 * cell_h), :int(8 * cell_w)].astype(np.float32)
    assert np.abs(behind - truth).mean() < 2.0  # the trail would leave the square's brightness behind
    assert smoother.restarted > 0


def test_smoothing_keeps_uint8_and_shape_and_resets():
    smoother = TemporalSmoother()
    img = cv2.cvtColor(_scene().astype(np.uint8), cv2.COLOR_RGB2BGR)
    for _ in range(3):
        out = smoother(img // 4, img)
        assert out.dtype == np.uint8 and out.shape == img.shape
    smoother.reset()
    assert np.array_equal(smoother(img // 4, img), img)  # after a reset the first frame passes unchanged


def test_band_edges_cut_the_grids_cells():
    from fusion.enhance.smoothing import band_edges

    assert band_edges(224, 592, 720).tolist() == [0, 16, 96, 176, 256, 336, 368]  # cells of 80 rows, cut
    assert band_edges(160, 640, 720).tolist() == [0, 80, 160, 240, 320, 400, 480]
    assert band_edges(0, 720, 720).tolist() == list(range(0, 721, 80))
    assert band_edges(236, 592, 720).tolist() == [0, 84, 164, 244, 324, 356]  # 4 rows to 240: one cell
    assert band_edges(100, 300, 480).tolist() == [0, 60, 113, 167, 200]  # cells of 53⅓ rows: rounded edges


@pytest.mark.parametrize("rows", [(160, 640), (224, 592)])
def test_a_band_is_smoothed_as_the_whole_frame_is_there(rows):
    """A band of rows (the replay's enhanced band) smoothed on its own: between the centres of its first and
    last whole cells every pixel is what smoothing the whole frame gives (the same cells, the same state);
    the rows outside the band are left as they are."""
    rng = np.random.default_rng(1)
    h, w = 720, 1280
    base = cv2.resize(_scene(), (w, h))
    whole, band = TemporalSmoother(), TemporalSmoother()
    r0, r1 = rows
    cell = h // GRID[1]
    inner = slice(-(-r0 // cell) * cell + cell // 2, (r1 // cell) * cell - cell // 2)
    for _ in range(6):
        enhanced = np.clip(base * rng.normal(1.0, 0.06) + rng.normal(0, 2, base.shape), 0, 255).astype(np.uint8)
        raw = np.clip(base * 0.1 + rng.normal(0, 0.5, base.shape), 0, 255).astype(np.uint8)
        a, b = whole(raw, enhanced), band(raw, enhanced, (r0, r1))
        assert np.abs(a[inner].astype(int) - b[inner]).max() <= 1
        assert np.array_equal(b[:r0], enhanced[:r0]) and np.array_equal(b[r1:], enhanced[r1:])
    assert not np.array_equal(b[r0:r1], enhanced[r0:r1])  # it did smooth
    assert band.restarted == whole.restarted == 0
    # a frame enhanced whole all the same (one the replay shows): the band's gains scale all of it, no seam
    enhanced = np.clip(base * 1.1, 0, 255).astype(np.uint8)
    c = band(raw, enhanced, (r0, r1), whole=True)
    scale = c.astype(np.float32).mean(axis=(1, 2)) / enhanced.astype(np.float32).mean(axis=(1, 2))
    assert np.abs(np.diff(scale)).max() < 0.01 and scale.max() < 0.97  # pulled back towards the average
    assert np.abs(scale[:r0] - scale[r0]).max() < 0.02 and np.abs(scale[r1:] - scale[r1 - 1]).max() < 0.02
