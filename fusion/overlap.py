"""Balancing cameras that report no exposure, from the surface points two of them see.

Auto-exposure makes one wall brighter in one camera than in the next. With each frame's exposure time and
gain that is undone exactly (`colour.frame_colour`); a camera that reports neither (a bag from another
recorder, a webcam whose driver hides them) is balanced instead from the points it shares with other
cameras. Corrected by each camera's own calibration, a point seen by two cameras should be the same light
in both, so the median log ratio of their luminances over the shared points is the ratio of the two
frames' exposures. The ratios of every pair that shares enough points are solved together (least squares
on log gains): cameras whose frame has an exposure are held where it put them, the others move; a camera
that shares too few points with any other keeps gain 1. The level of a rig where no camera reports its
exposure stays where the cameras' own auto-exposure put it on average (only the differences between
cameras are known).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from calib.camera import srgb_decode
from calib.rig import CameraConfig
from calib.types import CameraFrame, Scan

from .colour import FrameColour, exposure_product
from .colourise import ColouriseOptions, PoseFn, _sample, camera_views

MIN_SHARED_POINTS = 50  # fewer shared points than this say nothing about a pair
LUMINANCE_RANGE = (0.01, 0.85)  # linear light: darker is mostly noise, brighter may be clipped
GAIN_LIMITS = (1.0 / 16.0, 16.0)
LUMA = np.array([0.2126, 0.7152, 0.0722])  # linear sRGB → luminance
_HELD, _FREE = 1e3, 1e-3  # weights of the "stays at its gain" equation of a camera with / without exposure


def overlap_gains(scan: Scan, cameras: Sequence[CameraConfig], frames: Mapping[str, CameraFrame],
                  colours: Mapping[str, FrameColour], options: ColouriseOptions, poses: PoseFn | None = None
                  ) -> dict[str, float]:
    """Linear-light gains for the frames in `frames` that carry no exposure, to be applied on top of their
    `colours` (the correction each frame has so far), so that the points they share with other cameras
    take the same brightness; cameras that share too few points are left out (gain 1). {} when every
    frame has its exposure."""
    cams = [c for c in cameras if c.calibrated and c.name in frames]
    free = [c.name for c in cams if exposure_product(frames[c.name]) is None]
    if not free or len(cams) < 2:
        return {}
    views = camera_views(scan, cams, options, [frames[c.name].stamp for c in cams], poses)
    lum = np.full((len(cams), len(scan)), np.nan)
    for k, (cam, view) in enumerate(zip(cams, views)):
        idx = np.flatnonzero(view.visible)
        if len(idx):
            rgb = np.zeros((len(scan), 3), np.uint8)
            fc = colours.get(cam.name) or FrameColour.for_camera(cam)
            _sample(frames[cam.name].image, view.u, view.v, idx, None, np.inf, fc, "numba", rgb)
            y = srgb_decode(rgb[idx] / 255.0) @ LUMA
            lum[k, idx] = np.where((y >= LUMINANCE_RANGE[0]) & (y <= LUMINANCE_RANGE[1]), y, np.nan)
    rows, rhs, weights, paired = [], [], [], set()
    for a in range(len(cams)):
        for b in range(a + 1, len(cams)):
            both = np.isfinite(lum[a]) & np.isfinite(lum[b])
            n = int(both.sum())
            if n < MIN_SHARED_POINTS:
                continue
            row = np.zeros(len(cams))
            row[a], row[b] = 1.0, -1.0  # log g_a − log g_b = −median(log y_a − log y_b)
            rows.append(row)
            rhs.append(-float(np.median(np.log(lum[a, both]) - np.log(lum[b, both]))))
            weights.append(np.sqrt(n))
            paired.update((cams[a].name, cams[b].name))
    if not rows:
        return {}
    for k, cam in enumerate(cams):
        row = np.zeros(len(cams))
        row[k] = 1.0
        rows.append(row)
        rhs.append(0.0)
        weights.append(_FREE if cam.name in free else _HELD)
    w = np.asarray(weights)[:, None]
    x, *_ = np.linalg.lstsq(np.asarray(rows) * w, np.asarray(rhs) * w[:, 0], rcond=None)
    return {c.name: float(np.clip(np.exp(x[k]), *GAIN_LIMITS)) for k, c in enumerate(cams)
            if c.name in free and c.name in paired}
