"""The one place that drives every stage, one line per stage, like KISS-ICP's `register_frame`.

read (rotations on the host clock, frames per camera: `streams`) → sync (the sharp frame nearest each
camera's sweep) → colour correction and exposure normalisation → enhancement → temporal smoothing →
fusion (occlusion-aware colouring) → mapping → log/export. Enhancement, smoothing and mapping are hooks
until their stages land; each is a plain callable over the stage types.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from calib.rig import Rig
from calib.types import CameraFrame, ColouredScan
from fusion.colour import frame_colour, reference_exposure
from fusion.colourise import ColouriseOptions, ColourStats, PoseFn, colourise, options_for_scan

from .streams import RecordingStreams, Rotation

FrameStage = Callable[[dict[str, CameraFrame]], dict[str, CameraFrame]]


def _unchanged(frames: dict[str, CameraFrame]) -> dict[str, CameraFrame]:
    return frames


@dataclass
class Coloured:
    """What one rotation became: the coloured scan, where its points went, and the frames used."""

    scan: ColouredScan
    stats: ColourStats
    rotation: Rotation


@dataclass
class Pipeline:
    """Stages over one recording; `run()` yields every rotation, coloured."""

    streams: RecordingStreams
    options: ColouriseOptions | None = None
    poses: PoseFn | None = None  # time → world_T_lidar, for motion-aware colouring (mapping supplies it)
    enhance: FrameStage = _unchanged  # low-light enhancement (its own stage, later)
    smooth: FrameStage = _unchanged  # temporal smoothing of brightness across a camera's frames
    reference: float | None = field(default=None, init=False)

    @staticmethod
    def open(path: str | Path, rig: Rig | None = None, model: str | None = None, **kw) -> Pipeline:
        return Pipeline(RecordingStreams(path, rig, model), **kw)

    @property
    def rig(self) -> Rig:
        return self.streams.rig

    def colour(self, rotation: Rotation) -> Coloured:
        rig = self.rig
        frames = rotation.frames
        if self.options is None:  # the beam spacing as this recording's LiDAR spun
            self.options = options_for_scan(rotation.scan)
        if self.reference is None:
            self.reference = reference_exposure(frames)
        colours = {name: frame_colour(rig.camera(name), f, self.reference) for name, f in frames.items()}
        frames = self.enhance(frames)
        frames = self.smooth(frames)
        scan, stats = colourise(rotation.scan, rig.cameras, frames, colour=colours, poses=self.poses,
                                options=self.options,
                                blur_threshold=rig.fusion.blur_threshold)
        return Coloured(scan, stats, rotation)

    def run(self) -> Iterator[Coloured]:
        for rotation in self.streams.rotations():
            yield self.colour(rotation)
