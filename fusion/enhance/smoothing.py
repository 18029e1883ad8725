"""Temporal smoothing of enhanced frames, per camera.

An enhanced dark frame flickers: its noise, and the network's answer to it, differ frame by frame, so the
brightness of a wall seen by a still camera wobbles. Each enhanced frame's brightness on a coarse grid of
cells (16 × 9) is pulled towards the running average of its recent frames, cell by cell, and the frame is
scaled by the ratio (interpolated smoothly between cells). A cell whose *input* changed (a person walking
through, a lamp switched on, the camera turning) restarts from the new frame, so nothing trails behind a
moving object.

A frame enhanced in a band of its rows only (the replay's, `Enhancer(..., rows=)`) is smoothed in that band,
on the grid's cells cut to it (the first and last cell rows may be part-cells), so that its cells are the
whole frame's wherever they lie inside it; a band of other rows than the last one restarts the camera. A
frame of such a camera enhanced whole (one the replay shows) is scaled all over by the band's gains.
"""

from __future__ import annotations

import cv2
import numpy as np

GRID = (16, 9)  # cells across, down
KEEP = 0.7  # weight of the running average (0: no smoothing)
CHANGE = 0.2  # relative change of a cell's input brightness that restarts it
FLOOR = 4.0  # grey levels: changes in cells darker than this are judged against it
MIN_PART_ROWS = 8  # a band's part-cell thinner than this joins the next cell (its mean would be noise)


def _grey(image: np.ndarray) -> np.ndarray:
    return (cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image).astype(np.float32)


def _cells(image: np.ndarray) -> np.ndarray:
    return cv2.resize(_grey(image), GRID, interpolation=cv2.INTER_AREA)


def _band_cells(image: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """The grid's cells of a band whose cell rows end at `edges` (band rows, from 0): (rows, GRID[0])."""
    grey = _grey(image)
    return np.vstack([cv2.resize(grey[a:b], (GRID[0], 1), interpolation=cv2.INTER_AREA)
                      for a, b in zip(edges[:-1], edges[1:])])


def _scaled(image: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """`image` times `gain` (rows, columns of cells) enlarged to its size; the grid made 3-channel before
    enlarging: one full-size pass, not two (0.7×)."""
    if image.ndim == 3:
        gain = np.repeat(gain[:, :, None], image.shape[2], axis=2)
    h, w = image.shape[:2]
    return cv2.multiply(image, cv2.resize(np.ascontiguousarray(gain, np.float32), (w, h),
                                          interpolation=cv2.INTER_LINEAR), dtype=cv2.CV_8U)


def band_edges(r0: int, r1: int, height: int) -> np.ndarray:
    """Where the grid's cell rows start and end inside rows r0..r1 of a frame `height` rows high, in band
    rows (0 .. r1 − r0); a part-cell of fewer than `MIN_PART_ROWS` rows at either end joins its neighbour."""
    edges = np.round(np.arange(GRID[1] + 1) * height / GRID[1]).astype(int)
    inner = edges[(edges >= r0 + MIN_PART_ROWS) & (edges <= r1 - MIN_PART_ROWS)]
    return np.concatenate([[r0], inner, [r1]]) - r0


def _per_row(gain: np.ndarray, edges: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """The cells' gains (rows of cells, columns) interpolated linearly between the cells' centres to the
    rows' centres `pos` (band rows; held flat beyond the first and last centres), as OpenCV's resize
    interpolates the whole frame's grid: (len(pos), columns)."""
    centres = 0.5 * (edges[:-1] + edges[1:])
    i0 = np.clip(np.searchsorted(centres, pos) - 1, 0, len(centres) - 1)
    i1 = np.minimum(i0 + 1, len(centres) - 1)
    w = np.clip((pos - centres[i0]) / np.maximum(centres[i1] - centres[i0], 1e-9), 0.0, 1.0).astype(np.float32)
    return gain[i0] * (1 - w[:, None]) + gain[i1] * w[:, None]


class TemporalSmoother:
    """One per camera; `__call__(raw, enhanced)` returns the enhanced frame smoothed (see module docstring)."""

    def __init__(self, keep: float = KEEP, change: float = CHANGE) -> None:
        self.keep, self.change = keep, change
        self._input: np.ndarray | None = None
        self._state: np.ndarray | None = None
        self._rows: tuple[int, int] | None = None  # the band the state is for (None: the whole frame)
        self.restarted = 0  # cells restarted by a change of the input, over the stream

    def reset(self) -> None:
        self._input = self._state = self._rows = None

    def __call__(self, raw: np.ndarray, enhanced: np.ndarray, rows: tuple[int, int] | None = None,
                 whole: bool = False) -> np.ndarray:
        """`rows`: the band (start, stop) its cells are found in (the replay's enhanced band); None: the whole
        frame. `whole`: the frame was enhanced whole all the same (one the replay shows), so the band's gains
        scale all of it (held flat beyond the band's first and last cells), leaving no seam."""
        h = enhanced.shape[0]
        r0, r1 = (max(0, int(rows[0])), min(h, int(rows[1]))) if rows is not None else (0, h)
        if (r0, r1) == (0, h) or r1 <= r0:
            gain = self._gain(_cells(raw), _cells(enhanced), None)
            return enhanced if gain is None else _scaled(enhanced, gain)
        edges = band_edges(r0, r1, h)
        gain = self._gain(_band_cells(raw[r0:r1], edges), _band_cells(enhanced[r0:r1], edges), (r0, r1))
        if gain is None:
            return enhanced
        if whole:
            return _scaled(enhanced, _per_row(gain, edges, np.arange(-r0, h - r0) + 0.5))
        out = enhanced.copy()
        out[r0:r1] = _scaled(enhanced[r0:r1], _per_row(gain, edges, np.arange(r1 - r0) + 0.5))
        return out

    def _gain(self, cells_in: np.ndarray, cells_out: np.ndarray, rows: tuple[int, int] | None) -> np.ndarray | None:
        """Each cell's gain towards its running average (None: the camera starts afresh with this frame)."""
        if self._state is None or self._rows != rows or self._state.shape != cells_out.shape or self.keep <= 0:
            self._input, self._state, self._rows = cells_in, cells_out, rows
            return None
        changed = np.abs(cells_in - self._input) > self.change * np.maximum(self._input, FLOOR)
        self.restarted += int(changed.sum())
        self._state = np.where(changed, cells_out, self.keep * self._state + (1 - self.keep) * cells_out)
        self._input = cells_in
        return np.clip(self._state / np.maximum(cells_out, 1.0), 0.5, 2.0).astype(np.float32)
