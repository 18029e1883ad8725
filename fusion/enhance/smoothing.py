"""Temporal smoothing of enhanced frames, per camera.

An enhanced dark frame flickers: its noise, and the network's answer to it, differ frame by frame, so the
brightness of a wall seen by a still camera wobbles. Each enhanced frame's brightness on a coarse grid of
cells (16 × 9) is pulled towards the running average of its recent frames, cell by cell, and the frame is
scaled by the ratio (interpolated smoothly between cells). A cell whose *input* changed (a person walking
through, a lamp switched on, the camera turning) restarts from the new frame, so nothing trails behind a
moving object.
"""

from __future__ import annotations

import cv2
import numpy as np

GRID = (16, 9)  # cells across, down
KEEP = 0.7  # weight of the running average (0: no smoothing)
CHANGE = 0.2  # relative change of a cell's input brightness that restarts it
FLOOR = 4.0  # grey levels: changes in cells darker than this are judged against it


def _cells(image: np.ndarray) -> np.ndarray:
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    return cv2.resize(grey.astype(np.float32), GRID, interpolation=cv2.INTER_AREA)


class TemporalSmoother:
    """One per camera; `__call__(raw, enhanced)` returns the enhanced frame smoothed (see module docstring)."""

    def __init__(self, keep: float = KEEP, change: float = CHANGE) -> None:
        self.keep, self.change = keep, change
        self._input: np.ndarray | None = None
        self._state: np.ndarray | None = None
        self.restarted = 0  # cells restarted by a change of the input, over the stream

    def reset(self) -> None:
        self._input = self._state = None

    def __call__(self, raw: np.ndarray, enhanced: np.ndarray) -> np.ndarray:
        cells_in, cells_out = _cells(raw), _cells(enhanced)
        if self._state is None or self._state.shape != cells_out.shape or self.keep <= 0:
            self._input, self._state = cells_in, cells_out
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
