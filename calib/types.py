"""The plain data that crosses stages: a LiDAR rotation and a camera frame.

This module imports nothing of the project (only numpy), so the codec, the simulator, calibration, fusion
and mapping can all hand these around without pulling in each other's code.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np


@dataclass
class Scan:
    """One full rotation in the LiDAR frame (x forward, y left, z up, metres)."""

    index: int
    stamp: float  # time of the scan's last packet (s, host or sensor clock as decoded), the ROS convention
    xyz: np.ndarray  # (N, 3) float32
    intensity: np.ndarray  # (N,) uint8
    ring: np.ndarray  # (N,) uint16, 0 = lowest beam
    laser: np.ndarray  # (N,) uint8
    azimuth: np.ndarray  # (N,) uint16, 0.01°
    time: np.ndarray  # (N,) float64 absolute seconds per point
    return_type: np.ndarray  # (N,) uint8 bits: 1 strongest, 2 last, 4 second strongest
    packet_count: int

    def __len__(self) -> int:
        return len(self.time)


@dataclass
class CameraFrame:
    """One camera image at its capture time.

    `image` is (H, W, 3) uint8 in OpenCV's BGR order, as JPEGs decode; greyscale cameras give (H, W).
    Exposure and gain are what the camera reported with the frame (None when it reports nothing): fusion
    uses them to give one surface one brightness whichever camera sees it. `scale`: the image's size as a
    share of the camera's (0.5 for a frame decoded at half size, as the replay does by default): pixel
    coordinates of the camera's model are scaled to it where the image is read.
    """

    camera: str
    stamp: float  # capture time, seconds on the host clock
    image: np.ndarray
    exposure_s: float | None = None
    gain: float | None = None
    sharpness: float | None = None  # blur score the sync stage computed, None until it has
    scale: float = 1.0
    _greys: dict[float, np.ndarray] = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the image in pixels (not the camera's: see `scale`)."""
        return int(self.image.shape[1]), int(self.image.shape[0])

    def image_at(self, width: int, height: int) -> np.ndarray:
        """The image at its camera's size (`width` × `height`): as it is, or a smaller decode enlarged
        bilinearly (for what works in the camera's pixels on the image itself: a review file's view under
        the camera's pinhole, Algorithm 1)."""
        if self.scale == 1.0:
            return self.image
        import cv2

        return cv2.resize(self.image, (width, height), interpolation=cv2.INTER_LINEAR)

    @cached_property
    def brightness(self) -> float:
        """`calib.camera.brightness` of the image, found once: the replay asks for it several times a frame. A
        frame's image is not changed in place: a frame with another image is another `CameraFrame`
        (`dataclasses.replace` does not carry this over)."""
        from .camera import brightness

        return brightness(self.image)

    def grey(self, scale: float = 1.0) -> np.ndarray:
        """`calib.camera.grey_image` of the image at `scale` of the camera's size, found once per scale (the
        replay's decoding pool finds the odometry's beside the decode, off the thread that tracks it)."""
        if scale not in self._greys:
            from .camera import grey_image

            self._greys[scale] = grey_image(self.image, scale / self.scale)
        return self._greys[scale]

    def keep_grey(self, scale: float, grey: np.ndarray) -> None:
        """`grey(scale)` as found elsewhere (where the frame decoded)."""
        self._greys[scale] = grey


@dataclass
class ColouredScan:
    """A scan with a colour per point: what fusion hands to mapping and the replay.

    `camera[i]` is the index (into `cameras`) of the camera that coloured point i, -1 for none; `occluded[i]`
    marks a point inside some camera's view but hidden behind a nearer surface from every camera that has it
    in view (so it is left uncoloured rather than given the foreground's colour)."""

    scan: Scan
    rgb: np.ndarray  # (N, 3) uint8, sRGB; (0, 0, 0) where not coloured
    coloured: np.ndarray  # (N,) bool
    camera: np.ndarray  # (N,) int8
    occluded: np.ndarray  # (N,) bool
    cameras: tuple[str, ...]
    score: np.ndarray | None = None  # (N,) float32: how good the chosen view was (0..1), the map's weight

    def __len__(self) -> int:
        return len(self.coloured)
