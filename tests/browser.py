"""Screenshots of Rerun's web viewer in headless Chromium, patient with a loaded machine.

The viewer draws with software WebGL (SwiftShader); with the rest of the suite on the 2 cores one frame can
take longer than playwright's 30 s default, and a screenshot waits for a frame. So each screenshot may use
the whole time left to the test, and one that still times out is a try, not a failure.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np


def screenshot(page, path: Path, deadline: float) -> np.ndarray | None:
    """The page as a BGR image, or None when no frame came before `deadline` (a `time.monotonic()`)."""
    import cv2
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    left_ms = (deadline - time.monotonic()) * 1000.0
    if left_ms < 1000.0:
        return None
    try:
        page.screenshot(path=str(path), timeout=left_ms)
    except PlaywrightTimeout:
        return None
    return cv2.imread(str(path))
