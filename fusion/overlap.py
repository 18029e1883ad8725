"""Balancing cameras that report no exposure, from the surface points two of them see.

Auto-exposure makes one wall brighter in one camera than in the next. With each frame's exposure time and
gain that is undone exactly (`colour.frame_colour`); a camera that reports neither (a bag from another
recorder, a webcam whose driver hides them) is balanced instead from the points it shares with other
cameras. Corrected by each camera's own calibration, a point seen by two cameras should be the same light
in both, so the median log ratio of their luminances over the shared points is the ratio of the two
frames' exposures. The ratios of every pair that shares enough points are solved together (least squares
on log gains): cameras whose frame has an exposure are held where it put them (known, not unknowns), the
others move; a camera that shares too few points with any other keeps gain 1. The level of a rig where
no camera reports its exposure stays where the cameras' own auto-exposure put it on average (only the
differences between cameras are known; the replay keeps that level from rotation to rotation).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from calib.camera import LUMA, srgb_decode
from calib.rig import CameraConfig
from calib.types import CameraFrame, Scan

from .colour import FrameColour, exposure_product
from .colourise import CameraView, ColouriseOptions, PoseFn, ScanViews, _sample, scan_views

MIN_SHARED_POINTS = 50  # fewer shared points than this say nothing about a pair
LUMINANCE_RANGE = (0.01, 0.85)  # linear light: darker is mostly noise, brighter may be clipped
GAIN_LIMITS = (1.0 / 16.0, 16.0)
_GAUGE = 1e-3  # weight of "stays at gain 1" per camera balanced: sets the level where no camera is held


def shared_colours(scan: Scan, cameras: Sequence[CameraConfig], frames: Mapping[str, CameraFrame],
                   colours: Mapping[str, FrameColour], options: ColouriseOptions, poses: PoseFn | None = None,
                   found: ScanViews | None = None) -> tuple[list[CameraView], list[np.ndarray]]:
    """Each camera's view of the scan and the colour (N, 3) uint8, 0 where it does not see the point) its
    frame gives every point it sees, corrected by `colours` (3×3 box, as fusion samples). `found`: the views
    already found at these frames' stamps (`scan_views`, for these cameras or more)."""
    if found is None:
        found = scan_views(scan, cameras, options, [frames[c.name].stamp for c in cameras], poses)
    views = [found.view(c.name) for c in cameras]
    out = []
    for cam, view in zip(cameras, views):
        rgb = np.zeros((len(scan), 3), np.uint8)
        idx = np.flatnonzero(view.visible)
        if len(idx):
            fc = colours.get(cam.name) or FrameColour.for_camera(cam)
            _sample(frames[cam.name], view.u, view.v, idx, None, np.inf, fc, "numba", rgb)
        out.append(rgb)
    return views, out


def overlap_gains(scan: Scan, cameras: Sequence[CameraConfig], frames: Mapping[str, CameraFrame],
                  colours: Mapping[str, FrameColour], options: ColouriseOptions, poses: PoseFn | None = None,
                  prior: Mapping[str, float] | None = None, found: ScanViews | None = None) -> dict[str, float]:
    """Linear-light gains for the frames in `frames` that carry no exposure, to be applied on top of their
    `colours` (the correction each frame has so far), so that the points they share with other cameras
    take the same brightness; cameras that share too few points are left out (gain 1). {} when every
    frame has its exposure. `prior` (log gains, e.g. the last rotations') sets the level of a group of
    cameras no exposure ties down; without it such a group averages gain 1. `found`: as `shared_colours`."""
    cams = [c for c in cameras if c.calibrated and c.name in frames]
    free = [c.name for c in cams if exposure_product(frames[c.name]) is None]
    if not free or len(cams) < 2:
        return {}
    views, rgb = shared_colours(scan, cams, frames, colours, options, poses, found)
    log_lum = np.full((len(cams), len(scan)), np.nan)  # log luminance of the points each camera sees well
    for k, view in enumerate(views):
        idx = np.flatnonzero(view.visible)
        y = srgb_decode(rgb[k][idx] / 255.0) @ LUMA
        ok = (y >= LUMINANCE_RANGE[0]) & (y <= LUMINANCE_RANGE[1])
        log_lum[k, idx[ok]] = np.log(y[ok])
    # unknowns: the log gains of the cameras without exposure; a camera with one is held at gain 1
    column = {c.name: j for j, c in enumerate(c for c in cams if c.name in free)}
    rows, rhs, weights, paired = [], [], [], set()
    for a in range(len(cams)):
        for b in range(a + 1, len(cams)):
            ja, jb = column.get(cams[a].name), column.get(cams[b].name)
            if ja is None and jb is None:
                continue  # two held cameras: nothing to learn
            both = np.isfinite(log_lum[a]) & np.isfinite(log_lum[b])
            n = int(both.sum())
            if n < MIN_SHARED_POINTS:
                continue
            row = np.zeros(len(column))  # log g_a − log g_b = −median(log y_a − log y_b)
            if ja is not None:
                row[ja] = 1.0
            if jb is not None:
                row[jb] = -1.0
            rows.append(row)
            rhs.append(-float(np.median(log_lum[a, both] - log_lum[b, both])))
            weights.append(np.sqrt(n))
            paired.update(name for name in (cams[a].name, cams[b].name) if name in column)
    if not rows:
        return {}
    rows += list(np.eye(len(column)))
    rhs += [(prior or {}).get(name, 0.0) for name in column]
    weights += [_GAUGE] * len(column)
    w = np.asarray(weights)
    x, *_ = np.linalg.lstsq(np.asarray(rows) * w[:, None], np.asarray(rhs) * w, rcond=None)
    return {name: float(np.clip(np.exp(x[j]), *GAIN_LIMITS)) for name, j in column.items() if name in paired}
