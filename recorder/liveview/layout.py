"""How litmap shows a recording in Rerun: entity paths and the intensity colours, shared by `litmap
review` and the field live view so both draw the same data the same way (imports no rerun)."""

from __future__ import annotations

import numpy as np

TIMELINE = "time"  # wall-clock timestamps (host receive / capture time), seconds
WORLD = "world"
SCAN = "world/lidar/scan"  # a rotation, coloured by intensity
CAMERAS = "cameras"  # cameras/<name>: the JPEG as recorded
PLOTS = "plots"
DIAGNOSTICS = "diagnostics"  # /diagnostics as a text log


def camera_entity(camera: str) -> str:
    return f"{CAMERAS}/{camera}"


def intensity_colours(intensity: np.ndarray, full_scale: int = 100) -> np.ndarray:
    """Turbo colour map over 0..full_scale of the reflectivity (VeloView's default range: diffuse
    surfaces report 0–100, retro-reflectors 101–255 and saturate)."""
    return _turbo_lut(full_scale)[intensity]


_LUTS: dict[int, np.ndarray] = {}


def _turbo_lut(full_scale: int) -> np.ndarray:
    if full_scale not in _LUTS:
        import cv2

        levels = np.clip(np.arange(256) * 255.0 / full_scale, 0, 255).astype(np.uint8)
        _LUTS[full_scale] = np.ascontiguousarray(cv2.applyColorMap(levels[:, None], cv2.COLORMAP_TURBO)[:, 0, ::-1])
    return _LUTS[full_scale]
