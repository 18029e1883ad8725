"""The simple low-light methods our model is measured against, each measured the same way."""

from __future__ import annotations

import cv2
import numpy as np

from calib.camera import brightness


def gamma_to(image: np.ndarray, target: float) -> np.ndarray:
    """A global gamma that brings the mean brightness (0..1) to `target`."""
    mean = max(brightness(image), 1e-4)
    g = float(np.clip(np.log(target) / np.log(mean), 0.05, 1.0))
    lut = np.clip(255.0 * (np.arange(256) / 255.0) ** g, 0, 255).astype(np.uint8)
    return cv2.LUT(image, lut)


def clahe(image: np.ndarray, clip: float = 3.0, tiles: int = 8) -> np.ndarray:
    """Contrast-limited adaptive histogram equalisation of the lightness (L of Lab)."""
    lab = cv2.cvtColor(image, cv2.COLOR_BGR2LAB)
    lab[..., 0] = cv2.createCLAHE(clipLimit=clip, tileGridSize=(tiles, tiles)).apply(lab[..., 0])
    return cv2.cvtColor(lab, cv2.COLOR_LAB2BGR)


def gamma_denoised(image: np.ndarray, target: float, strength: float = 10.0) -> np.ndarray:
    """Gamma to the target brightness, then OpenCV's non-local means colour denoiser."""
    return cv2.fastNlMeansDenoisingColored(gamma_to(image, target), None, strength, strength, 7, 21)
