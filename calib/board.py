"""Checkerboard detection: inner corners to sub-pixel precision, and what a view of the board looks like.

A board is named by its squares, as the paper does (10×7 squares = 9×6 inner corners). Corners are found
with `cv2.findChessboardCorners` and refined with `cv2.cornerSubPix` — the pipeline of OpenCV's own
calibration sample, so its published result on its sample images is reproduced — with the search window
scaled to the board's squares in the image (a window wider than half a square pulls corners towards the
neighbouring ones; OpenCV's fixed 11 px suits its 640×480 samples, where squares are 32–46 px).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import cv2
import numpy as np

MAX_WINDOW_PX = 11  # OpenCV's sample: cornerSubPix(…, Size(11, 11), …)
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 1e-4)


@dataclass(frozen=True)
class Board:
    """A checkerboard: squares across and down, and the side of one square (m)."""

    cols: int  # squares
    rows: int
    square_m: float

    @property
    def inner(self) -> tuple[int, int]:
        """Inner corners (across, down): what OpenCV's detector is asked for."""
        return self.cols - 1, self.rows - 1

    def object_points(self) -> np.ndarray:
        """(N, 3) float32 corners in the board frame, row-major as OpenCV orders them."""
        nx, ny = self.inner
        j, i = np.mgrid[0:ny, 0:nx]
        return np.stack([i.ravel() * self.square_m, j.ravel() * self.square_m, np.zeros(nx * ny)], 1).astype(np.float32)


def parse_board(text: str, square_m: float) -> Board:
    """`COLSxROWS` in squares (e.g. 10x7) and the square side in metres."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", text or "")
    if not m:
        raise ValueError(f"--board: expected COLSxROWS in squares such as 10x7, got {text!r}")
    cols, rows = int(m.group(1)), int(m.group(2))
    if cols < 3 or rows < 3 or cols == rows:
        raise ValueError(f"--board: a board needs at least 3×3 squares and a different count across and down "
                         f"(so its orientation is known), got {cols}×{rows}")
    if not (np.isfinite(square_m) and 0.001 <= square_m <= 1.0):
        raise ValueError(f"--square: expected the side of one square in metres (e.g. 0.04), got {square_m}")
    return Board(cols, rows, float(square_m))


@dataclass
class BoardView:
    """The board's inner corners found in one image."""

    name: str
    corners: np.ndarray  # (N, 2) float32 pixels, OpenCV's order
    across: int  # inner corners across (the grid's row length)
    square_px: float  # median side of a square in the image
    window_px: int  # cornerSubPix half-window used

    def footprint(self, width: int, height: int) -> np.ndarray:
        """What the view adds to a calibration: board centre (x, y, 0..1), size (share of the diagonal) and
        tilt (how far the board's outline is from a parallelogram), for choosing diverse views."""
        c = self.corners
        centre = c.mean(0) / [width, height]
        span = np.linalg.norm(c.max(0) - c.min(0)) / np.hypot(width, height)
        return np.array([centre[0], centre[1], span, self.tilt()])

    def tilt(self) -> float:
        """Perspective of the board: relative difference of opposite outline edges (0 for a face-on board)."""
        grid = self.corners.reshape(-1, self.across, 2)
        top, bottom = np.linalg.norm(grid[0, -1] - grid[0, 0]), np.linalg.norm(grid[-1, -1] - grid[-1, 0])
        left, right = np.linalg.norm(grid[-1, 0] - grid[0, 0]), np.linalg.norm(grid[-1, -1] - grid[0, -1])
        return float(abs(top - bottom) / max(top + bottom, 1e-9) + abs(left - right) / max(left + right, 1e-9))


def _grey(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.dtype != np.uint8:
        image = cv2.convertScaleAbs(image, alpha=255.0 / max(float(image.max()), 1.0))
    return image


def find_board(image: np.ndarray, board: Board, name: str = "", fast: bool = False) -> BoardView | None:
    """The board's inner corners in `image` (BGR or grey), or None when the whole board is not in view.
    `fast` only checks whether a board is there (no sub-pixel refinement), for scanning many frames."""
    grey = _grey(image)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | (cv2.CALIB_CB_FAST_CHECK if fast else 0)
    ok, corners = cv2.findChessboardCorners(grey, board.inner, flags=flags)
    if not ok or corners is None:
        return None
    nx, ny = board.inner
    grid = corners.reshape(ny, nx, 2)
    side = float(np.median(np.concatenate([np.linalg.norm(np.diff(grid, axis=1), axis=2).ravel(),
                                           np.linalg.norm(np.diff(grid, axis=0), axis=2).ravel()])))
    window = int(np.clip(round(0.3 * side), 3, MAX_WINDOW_PX))
    if not fast:
        corners = cv2.cornerSubPix(grey, corners, (window, window), (-1, -1), SUBPIX_CRITERIA)
    return BoardView(name, corners.reshape(-1, 2).astype(np.float32), nx, side, window)


def board_sharpness(image: np.ndarray, view: BoardView) -> float:
    """How crisp the board's edges are: the Laplacian's variance inside the board's outline divided by the
    image contrast there (so a dim frame of a sharp board scores what a bright one does); higher = sharper."""
    grey = _grey(image).astype(np.float32)
    x0, y0 = np.floor(view.corners.min(0)).astype(int)
    x1, y1 = np.ceil(view.corners.max(0)).astype(int) + 1
    patch = grey[max(y0, 0):max(y1, 1), max(x0, 0):max(x1, 1)]
    if patch.size < 16:
        return 0.0
    detail = float(cv2.Laplacian(patch, cv2.CV_32F).var())
    contrast = float(patch.var())
    return detail / max(contrast, 1e-6)
