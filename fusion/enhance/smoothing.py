"""Temporal smoothing of enhanced frames, per camera.

An enhanced dark frame flickers: its noise, and the network's answer to it, differ frame by frame, so the
brightness of a wall seen by a still camera wobbles. Each enhanced frame's brightness on a coarse grid of
cells (16 × 9) is pulled towards the running average of its recent frames, cell by cell, and the frame is
scaled by the ratio (interpolated smoothly between cells). A cell whose *input* changed (a person walking
through, a lamp switched on, the camera turning) restarts from the new frame, so nothing trails behind a
moving object.

A frame enhanced in a band of its rows only (the replay's, `Enhancer(..., rows=)`) is smoothed in that band,
on the grid's cells there: the band is made of whole cell rows (`cell_rows`), so that its cells are the
whole frame's. A band of other cells than the last one restarts the camera.
"""

from __future__ import annotations

import cv2
import numpy as np

GRID = (16, 9)  # cells across, down
KEEP = 0.7  # weight of the running average (0: no smoothing)
CHANGE = 0.2  # relative change of a cell's input brightness that restarts it
FLOOR = 4.0  # grey levels: changes in cells darker than this are judged against it


def _cells(image: np.ndarray, grid: tuple[int, int] = GRID) -> np.ndarray:
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    return cv2.resize(grey.astype(np.float32), grid, interpolation=cv2.INTER_AREA)


def cell_rows(top: float, bottom: float, height: int) -> tuple[int, int]:
    """The rows (start, stop) of the fewest whole cell rows of the grid that hold rows `top`..`bottom`."""
    edges = np.round(np.arange(GRID[1] + 1) * height / GRID[1]).astype(int)
    k0 = int(np.clip(np.searchsorted(edges, top, side="right") - 1, 0, GRID[1] - 1))
    k1 = int(np.clip(np.searchsorted(edges, bottom, side="left"), k0 + 1, GRID[1]))
    return int(edges[k0]), int(edges[k1])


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

    def __call__(self, raw: np.ndarray, enhanced: np.ndarray, rows: tuple[int, int] | None = None) -> np.ndarray:
        """`rows`: the band (start, stop) of whole cell rows (`cell_rows`) that was enhanced; None: the frame."""
        h = enhanced.shape[0]
        if rows is None or tuple(rows) == (0, h):
            return self._smoothed(raw, enhanced, None, GRID)
        r0, r1 = rows
        out = enhanced.copy()
        out[r0:r1] = self._smoothed(raw[r0:r1], enhanced[r0:r1], (r0, r1),
                                    (GRID[0], max(1, round(GRID[1] * (r1 - r0) / h))))
        return out

    def _smoothed(self, raw: np.ndarray, enhanced: np.ndarray, rows: tuple[int, int] | None,
                  grid: tuple[int, int]) -> np.ndarray:
        cells_in, cells_out = _cells(raw, grid), _cells(enhanced, grid)
        if self._state is None or self._rows != rows or self._state.shape != cells_out.shape or self.keep <= 0:
            self._input, self._state, self._rows = cells_in, cells_out, rows
            return enhanced
        changed = np.abs(cells_in - self._input) > self.change * np.maximum(self._input, FLOOR)
        self.restarted += int(changed.sum())
        self._state = np.where(changed, cells_out, self.keep * self._state + (1 - self.keep) * cells_out)
        self._input = cells_in
        gain = np.clip(self._state / np.maximum(cells_out, 1.0), 0.5, 2.0).astype(np.float32)
        h, w = enhanced.shape[:2]
        if enhanced.ndim == 3:  # the grid made 3-channel before enlarging: one full-size pass, not two (0.7×)
            gain = np.ascontiguousarray(np.repeat(gain[:, :, None], enhanced.shape[2], axis=2))
        return cv2.multiply(enhanced, cv2.resize(gain, (w, h), interpolation=cv2.INTER_LINEAR), dtype=cv2.CV_8U)
