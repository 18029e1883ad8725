"""Colour correction and exposure normalisation of camera frames (DESIGN.md §6).

Each camera's colour calibration (`reference = gain × measured + offset` per channel, or a 3×3 matrix and
offset) maps its sRGB-encoded values onto the chart's reference. Auto-exposure then makes the same wall
brighter in one frame or camera than in another, so the corrected colour is turned into linear light and
scaled by `reference exposure / (exposure time × gain)` of the frame, then encoded again: one surface gets
one colour whichever camera sees it, at whatever exposure. Applied only at the sampled points, never over
whole images: a per-channel calibration as one interpolated table per channel and frame
(`FrameColour.tables`), a 3×3 one through lookup tables of the sRGB curve (`DECODE_LUT`, `ENCODE_LUT`).

Cameras that report no exposure are balanced from the points two cameras both see (`overlap.overlap_gains`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import numpy as np

from calib.camera import srgb_decode, srgb_encode
from calib.rig import CameraConfig
from calib.types import CameraFrame

LUT_SIZE = 4096
DECODE_LUT = srgb_decode(np.linspace(0.0, 1.0, LUT_SIZE)).astype(np.float64)
ENCODE_LUT = np.rint(srgb_encode(np.linspace(0.0, 1.0, LUT_SIZE) ** 2) * 255).astype(np.float64)  # by √linear
_IDENTITY = np.hstack([np.eye(3), np.zeros((3, 1))])
TABLE_STEPS = 2  # a per-channel correction is tabulated every half level of a pixel mean, and interpolated
MIN_EXPOSURE_S = 1e-6  # a reported exposure shorter than this is a fault, not an exposure


@dataclass(frozen=True)
class FrameColour:
    """How one frame's pixel values become reference colours: `affine` (3×4, matrix | offset, in 0..1
    sRGB-encoded units, from the rig's colour calibration), then linear light × `exposure_scale`."""

    affine: np.ndarray = field(default_factory=lambda: np.hstack([np.eye(3), np.zeros((3, 1))]))
    exposure_scale: float = 1.0

    @cached_property
    def plain(self) -> bool:
        """True when the correction changes nothing (the pixel values are the colours)."""
        return self.exposure_scale == 1.0 and bool(np.array_equal(self.affine, _IDENTITY))

    @cached_property
    def per_channel(self) -> bool:
        """True when each output channel depends on its own input only (gains and offsets, no 3×3 mixing):
        the whole correction is then one table per channel (`tables`)."""
        m = np.asarray(self.affine)[:, :3]
        return bool(np.array_equal(m, np.diag(np.diag(m))))

    @cached_property
    def tables(self) -> np.ndarray:
        """(3, 255 × TABLE_STEPS + 2) float32: the corrected value (0..255, before rounding) of a pixel mean
        m at [ch, m × TABLE_STEPS], linearly interpolated in between, for `per_channel` corrections: the
        3×3 path's chain (`correct_means`) evaluated exactly rather than through its lookup tables."""
        a = np.asarray(self.affine, np.float64)
        return _channel_tables(np.diag(a[:, :3]).tobytes(), a[:, 3].tobytes(), float(self.exposure_scale))

    @staticmethod
    def for_camera(camera: CameraConfig, exposure_scale: float = 1.0) -> FrameColour:
        m = camera.colour_matrix if camera.colour_matrix is not None else np.diag(camera.colour_gains)
        return FrameColour(np.hstack([m, np.asarray(camera.colour_offsets).reshape(3, 1)]), float(exposure_scale))


@lru_cache(maxsize=64)
def _channel_tables(gains: bytes, offsets: bytes, exposure_scale: float) -> np.ndarray:
    """`FrameColour.tables`, kept for the corrections that come back frame after frame (a fixed exposure, the
    same camera's calibration): building one costs ~65 µs, four a rotation. Shared: never written to."""
    m = np.arange(255 * TABLE_STEPS + 2) / (255.0 * TABLE_STEPS)
    g, o = np.frombuffer(gains, np.float64), np.frombuffer(offsets, np.float64)
    e = np.clip(g[:, None] * m + o[:, None], 0.0, 1.0)
    return (srgb_encode(np.clip(srgb_decode(e) * exposure_scale, 0.0, 1.0)) * 255.0).astype(np.float32)


def correct_means(mean: np.ndarray, affine: np.ndarray, exposure: float) -> np.ndarray:
    """(N, 3) pixel means (0..255, RGB) → corrected uint8 colours: `affine` in sRGB-encoded 0..1 units, then
    linear light × `exposure`, encoded again through the lookup tables."""
    c = np.asarray(mean, np.float64) / 255.0
    e = np.clip(c @ affine[:, :3].T + affine[:, 3], 0.0, 1.0)
    n = LUT_SIZE - 1
    lin = np.clip(DECODE_LUT[(e * n + 0.5).astype(int)] * exposure, 0.0, 1.0)
    return ENCODE_LUT[(np.sqrt(lin) * n + 0.5).astype(int)].astype(np.uint8)


def exposure_product(frame: CameraFrame) -> float | None:
    """Exposure time × gain of a frame (s), as `exposure_times_gain` has it."""
    return exposure_times_gain(frame.exposure_s, frame.gain)


def exposure_times_gain(exposure_s: float | None, gain: float | None) -> float | None:
    """Exposure time × gain (s), None when the camera reported no exposure (or one that cannot be: not
    finite, or under a microsecond); a gain that is 0 (unknown) or not finite counts as 1."""
    if exposure_s is None or not math.isfinite(exposure_s) or exposure_s < MIN_EXPOSURE_S:
        return None
    return float(exposure_s) * (float(gain) if gain is not None and math.isfinite(gain) and gain > 0 else 1.0)


def reference_exposure(frames: Mapping[str, CameraFrame]) -> float | None:
    """The exposure every frame is normalised to: the median exposure × gain of these frames (take it once,
    from a recording's first rotation, so that later changes of auto-exposure are normalised too)."""
    products = [p for f in frames.values() if (p := exposure_product(f)) is not None]
    return float(np.median(products)) if products else None


def frame_colour(camera: CameraConfig, frame: CameraFrame, reference: float | None) -> FrameColour:
    """The correction of one frame: the camera's calibration, then its exposure normalised to the exposure
    its calibration was made at (`colour.exposure_s` in the rig), else to the recording's `reference`; none
    when the frame carries no exposure (the replay then balances it: `overlap.overlap_gains`)."""
    product = exposure_product(frame)
    target = camera.colour_exposure_s if camera.colour_exposure_s is not None else reference
    scale = target / product if target is not None and product is not None else 1.0
    return FrameColour.for_camera(camera, scale)
