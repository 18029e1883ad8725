"""Enhancement as a stage over one rotation's frames: which frames are enhanced (dark ones, or all, or
none), the model run once for all of them, and each camera's temporal smoothing.

Fusion samples a frame only in the rows the scan's points land in (`rows`, from the cameras' views), so a
frame is enhanced in those rows only (with a margin, in whole blocks of the network's coarsest grid),
about half the model's work on the rig's cameras. A camera's frame is enhanced whole the first time (which
teaches the stage the band's share of the frame's brightness, for the exposure step: `Enhancer`), whenever
its band grows, every `WHOLE_EVERY` frames (the share follows the scene), and whenever the caller will
show it (`shown`, e.g. the review file's camera images).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from calib.types import CameraFrame
from fusion.parallel import available_cores, run_all

from .runtime import Enhancer, frame_level, wants_enhancing
from .smoothing import TemporalSmoother

MODES = ("auto", "on", "off")
ROW_MARGIN_PX = 16  # beyond the points' rows; fusion's sampling window reaches 6 px
BAND_BLOCK_PX = 32  # a band's edges on the network's coarsest grid (1/32 of the frame it is given), as the
# whole frame's lie
WHOLE_EVERY = 25  # a camera's frames enhanced in its band between two it enhances whole


@dataclass
class EnhanceStage:
    enhancer: Enhancer
    mode: str = "auto"  # auto: frames darker than `dark_threshold`; on: every frame; off: none
    dark_threshold: float = 0.12
    smoothers: dict[str, TemporalSmoother] = field(default_factory=dict)
    # per camera: the band its frames are enhanced in (it only grows: a band that moved would restart the
    # smoothing), that band's share of the whole frame's brightness after enhancement, and how many of its
    # frames were enhanced in the band since the last whole one
    bands: dict[str, tuple[int, int]] = field(default_factory=dict)
    shares: dict[str, float] = field(default_factory=dict)
    since_whole: dict[str, int] = field(default_factory=dict)
    whole: tuple[str, ...] = ()  # the cameras whose frame the last `enhance` enhanced whole

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"enhancement mode must be one of {', '.join(MODES)}, got {self.mode!r}")

    def wanted(self, frame: CameraFrame) -> bool:
        return wants_enhancing(frame.image, self.mode, self.dark_threshold, frame.brightness)

    def enhance(self, frames: dict[str, CameraFrame], rows: dict[str, tuple[int, int]] | None = None,
                shown: Callable[[str], bool] | None = None) -> tuple[dict[str, CameraFrame], tuple[str, ...]]:
        """The frames with the dark ones enhanced (side by side, on all cores) and their names. `rows`: per
        camera, the band of its frame that is needed (`band_rows`); a camera without one is enhanced whole,
        and so is one whose band grew, whose share is due (`WHOLE_EVERY`) or that `shown` names."""
        names = tuple(n for n, f in frames.items() if self.wanted(f))
        if not names:
            self.whole = ()
            return frames, ()
        part = {}
        for n in (n for n in names if n in (rows or {})):
            old, new = self.bands.get(n), rows[n]
            band = self.bands[n] = new if old is None else (min(old[0], new[0]), max(old[1], new[1]))
            due = self.since_whole.get(n, 0) >= WHOLE_EVERY or (shown is not None and shown(n))
            if band == old and n in self.shares and not due:
                part[n] = band
                self.since_whole[n] = self.since_whole.get(n, 0) + 1
            else:
                self.shares.pop(n, None)
        images = self.enhancer([frames[n].image for n in names], [part.get(n) for n in names],
                               [self.shares.get(n, 1.0) for n in names])
        out = dict(frames)
        for n, image in zip(names, images):
            out[n] = replace(frames[n], image=image)
            if n in self.bands and n not in part:  # enhanced whole: what its band's share of the brightness is
                r0, r1 = self.bands[n]
                self.shares[n] = frame_level(image[r0:r1]) / max(frame_level(image), 1e-3)
                self.since_whole[n] = 0
        self.whole = tuple(n for n in names if n not in part)
        return out, names

    def smooth(self, raw: dict[str, CameraFrame], frames: dict[str, CameraFrame],
               enhanced: tuple[str, ...]) -> dict[str, CameraFrame]:
        """Each enhanced frame smoothed against its camera's recent frames (on its band's cells, where it has
        one); a camera whose frames are not enhanced (it became bright) starts afresh next time."""
        out = dict(frames)
        for name in frames:
            smoother = self.smoothers.setdefault(name, TemporalSmoother())
            if name not in enhanced:
                smoother.reset()
                for state in (self.bands, self.shares, self.since_whole):
                    state.pop(name, None)

        def smoothed(name: str) -> np.ndarray:  # OpenCV lets go of the GIL: the cameras side by side
            return self.smoothers[name](raw[name].image, frames[name].image, self.bands.get(name),
                                        whole=name in self.whole)

        for name, image in zip(enhanced, run_all(smoothed, enhanced, available_cores())):
            out[name] = replace(frames[name], image=image)
        return out


def band_rows(v: np.ndarray, height: int) -> tuple[int, int] | None:
    """The band of a frame `height` rows high that holds the image rows `v` of the points a camera sees,
    with a margin, in whole blocks of `BAND_BLOCK_PX` rows; None when it sees none."""
    if not len(v):
        return None
    top = int(np.floor((float(v.min()) - ROW_MARGIN_PX) / BAND_BLOCK_PX)) * BAND_BLOCK_PX
    bottom = int(np.ceil((float(v.max()) + 1 + ROW_MARGIN_PX) / BAND_BLOCK_PX)) * BAND_BLOCK_PX
    return max(0, top), min(height, bottom)
