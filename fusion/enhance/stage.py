"""Enhancement as a stage over one rotation's frames: which frames are enhanced (dark ones, or all, or
none), the model run once for all of them, and each camera's temporal smoothing."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from calib.types import CameraFrame

from .runtime import Enhancer, wants_enhancing
from .smoothing import TemporalSmoother

MODES = ("auto", "on", "off")


@dataclass
class EnhanceStage:
    enhancer: Enhancer
    mode: str = "auto"  # auto: frames darker than `dark_threshold`; on: every frame; off: none
    dark_threshold: float = 0.12
    smoothers: dict[str, TemporalSmoother] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"enhancement mode must be one of {', '.join(MODES)}, got {self.mode!r}")

    def wanted(self, frame: CameraFrame) -> bool:
        return wants_enhancing(frame.image, self.mode, self.dark_threshold, frame.brightness)

    def enhance(self, frames: dict[str, CameraFrame]) -> tuple[dict[str, CameraFrame], tuple[str, ...]]:
        """The frames with the dark ones enhanced (side by side, on all cores) and their names."""
        names = tuple(n for n, f in frames.items() if self.wanted(f))
        if not names:
            return frames, ()
        out = dict(frames)
        for n, image in zip(names, self.enhancer([frames[n].image for n in names])):
            out[n] = replace(frames[n], image=image)
        return out, names

    def smooth(self, raw: dict[str, CameraFrame], frames: dict[str, CameraFrame],
               enhanced: tuple[str, ...]) -> dict[str, CameraFrame]:
        """Each enhanced frame smoothed against its camera's recent frames; a camera whose frames are not
        enhanced (it became bright) starts afresh next time."""
        out = dict(frames)
        for name in frames:
            smoother = self.smoothers.setdefault(name, TemporalSmoother())
            if name in enhanced:
                out[name] = replace(frames[name], image=smoother(raw[name].image, frames[name].image))
            else:
                smoother.reset()
        return out
