"""The one place that drives every stage, one line per stage, like KISS-ICP's `register_frame`.

read (rotations on the host clock, frames per camera: `streams`) → odometry (the rotation's pose: fusion
needs the motion; the candidate frames decode and their corners are tracked meanwhile, then help where the
scan is degenerate) → sync
(the sharp frame nearest each camera's sweep; unscored while the odometry says the rig is still) →
colour correction and
exposure normalisation (cameras that report no exposure balanced from the points they share with others)
→ enhancement (dark frames through our model, in the band of rows the scan's points land in: the
cameras' views are found first where a frame is dark) → temporal smoothing (per camera) →
fusion (occlusion-aware colouring) → map → log/export (`run.py`). An enhanced frame looks as if lit like
the frames the camera's colour was calibrated on, so it takes the calibration without the exposure step.
Rotations overlap: while rotation k's scan registers in KISS-ICP's own process (`mapping.registration`)
and its frames (decoding since rotation k−1 was read: `streams`) are tracked here, rotation k−1 is
coloured and mapped on a thread of its own (its kernels let go of Python's lock, as OpenCV does for the
tracking), while the corners of k−1's frames are found here; then rotation k−1 is handed to the caller to
log, and rotation k goes to the colouring thread.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from calib.camera import rescaled_pixels
from calib.rig import Rig
from calib.types import CameraFrame, ColouredScan, Scan
from fusion.colour import FrameColour, exposure_product, frame_colour, reference_exposure
from fusion.colourise import (
    ColouriseOptions,
    ColourStats,
    ScanViews,
    colourise,
    frame_stamps,
    options_for_scan,
    scan_views,
)
from fusion.enhance.stage import EnhanceStage, band_rows
from fusion.overlap import overlap_gains
from fusion.parallel import workers_for
from fusion.sync import STILL_BLUR_PX, expected_blur_px
from mapping.colour_map import ColourMap
from mapping.odometry import Odometry, OdometryConfig, OdometryStep, Trajectory

from .streams import REPLAY_RESOLUTION, RESOLUTIONS, RecordingStreams, Rotation

BALANCE_SMOOTHING = 0.5  # share of a rotation's own overlap estimate in a camera's balancing gain
COLOURING_THREAD_PREFIX = "colouring"  # the thread that colours and maps rotations beside the odometry


@dataclass
class Coloured:
    """What one rotation became: the coloured scan, where its points went, its pose, the frames used,
    and the time each stage took."""

    scan: ColouredScan
    stats: ColourStats
    rotation: Rotation
    pose: np.ndarray  # world_T_lidar at the rotation's last point
    frames: dict[str, CameraFrame]  # the frames fusion used (enhanced where they were)
    enhanced: tuple[str, ...] = ()  # cameras whose frame was enhanced
    whole: tuple[str, ...] = ()  # of those, the ones enhanced whole (the others in their band of rows only)
    stage_ms: dict[str, float] = field(default_factory=dict)
    odometry: OdometryStep | None = None  # how the pose was found
    problems: tuple[str, ...] = ()  # lines its colouring found for the recording's problems (once each)


@dataclass
class Pipeline:
    """Stages over one recording; `run()` yields every rotation, coloured and mapped."""

    streams: RecordingStreams
    options: ColouriseOptions | None = None
    odometry: Odometry | None = None  # None: a still rig (every rotation at the origin)
    colour_map: ColourMap | None = None
    enhancement: EnhanceStage | None = None  # low-light enhancement and its temporal smoothing
    exposure_step: bool = True
    colouring: bool = True  # False: rotations with their poses only (no colour, fusion or map), for calib latency
    # whether camera NAME's frame at rotation STAMP will be shown (its enhanced frame is then made whole;
    # fusion needs only the rows the points land in): the review file's camera images
    shown: Callable[[str, float], bool] | None = None
    reference: float | None = field(default=None, init=False)
    # log gains of the cameras that report no exposure, from the points they share with others, smoothed
    balance: dict[str, float] = field(default_factory=dict, init=False)

    @staticmethod
    def open(paths: str | Path | list, rig: Rig | None = None, model: str | None = None, *, mapping: bool = True,
             start_s: float | None = None, end_s: float | None = None, voxel_m: float = 0.05,
             enhance: str = "off", resolution: str = REPLAY_RESOLUTION, **kw) -> Pipeline:
        """A pipeline over a recording; `enhance` auto (dark frames), on or off (see `EnhanceStage`); frames
        decoded, enhanced and coloured at `resolution` (`RESOLUTIONS`)."""
        if resolution not in RESOLUTIONS:
            raise ValueError(f"resolution must be one of {', '.join(RESOLUTIONS)}, got {resolution!r}")
        config = OdometryConfig()
        # KISS-ICP's process starts first: its interpreter's start (~0.7 s) runs while the recording opens
        registration = config.registration_process() if mapping and "odometry" not in kw else None
        try:
            streams = RecordingStreams(paths, rig, model, start_s, end_s, RESOLUTIONS[resolution])
            if enhance != "off" and any(c.calibrated for c in streams.rig.cameras):
                from fusion.enhance import Enhancer, EnhancerError

                try:
                    kw.setdefault("enhancement", EnhanceStage(Enhancer(), enhance, streams.rig.fusion.dark_threshold))
                except EnhancerError as err:
                    if enhance == "on":
                        raise
                    streams.problems.append(f"{err}: dark frames are not enhanced")
            if registration is not None:
                kw["odometry"] = Odometry(config, streams.rig.cameras, registration=registration)
        except BaseException:
            if registration is not None:
                registration.close()
            raise
        if mapping:
            kw.setdefault("colour_map", ColourMap(voxel_m))
        return Pipeline(streams, **kw)

    @property
    def rig(self) -> Rig:
        return self.streams.rig

    def colours(self, frames: dict[str, CameraFrame]) -> dict[str, FrameColour]:
        if self.reference is None:
            self.reference = reference_exposure(frames)
        if not self.exposure_step:
            return {n: FrameColour.for_camera(self.rig.camera(n)) for n in frames}
        return {n: frame_colour(self.rig.camera(n), f, self.reference) for n, f in frames.items()}

    def balanced(self, scan: Scan, frames: dict[str, CameraFrame], colours: dict[str, FrameColour],
                 views: ScanViews, poses: Trajectory | None) -> tuple[dict[str, FrameColour], list[str]]:
        """`colours` with the frames that carry no exposure balanced against the other cameras from the points
        they share (`fusion.overlap`, from the cameras' `views` that fusion then takes too), each camera's
        gain smoothed over rotations (a rotation's estimate comes from a few hundred points; a camera that
        shares none this time keeps its last gain). Where no exposure ties a group of cameras down only
        their ratios are known: the group keeps the level its cameras had before, so that the map's
        brightness does not wander with which pairs overlapped. Also the lines it has for the recording's
        problems (a camera balanced for the first time)."""
        found = {n: math.log(g) for n, g in overlap_gains(scan, self.rig.cameras, frames, colours, self.options,
                                                          poses, self.balance, views).items()}
        problems = []
        for name, x in found.items():
            if name not in self.balance:
                problems.append(f"{name}: the camera reports no exposure; its brightness is balanced against the "
                                "other cameras' from the points they share")
            old = self.balance.get(name, x)
            self.balance[name] = old + BALANCE_SMOOTHING * (x - old)
        out = dict(colours)
        for name in (n for n, f in frames.items() if exposure_product(f) is None):
            if name in self.balance:
                fc = out[name]
                out[name] = FrameColour(fc.affine, fc.exposure_scale * math.exp(self.balance[name]))
        return out, problems

    def still(self, frames: dict[str, CameraFrame]) -> bool:
        """Whether the rig moves too little for any camera's exposure to be motion-blurred (so that the
        next rotation's frames need no blur scoring); never without odometry."""
        if self.odometry is None or len(self.odometry.trajectory) < 3:
            return False
        turn, speed = self.odometry.trajectory.motion()
        for cam in self.rig.cameras:
            if not cam.calibrated:
                continue
            frame = frames.get(cam.name)
            exposure = frame.exposure_s if frame is not None and frame.exposure_s else 1.0 / cam.fps
            if expected_blur_px(turn, speed, exposure, float(cam.K[0, 0])) >= STILL_BLUR_PX:
                return False
        return True

    def enhance(self, frames: dict[str, CameraFrame], rows: dict[str, tuple[int, int]] | None,
                stamp: float) -> tuple[dict[str, CameraFrame], tuple[str, ...]]:
        if not self.enhancement:
            return frames, ()
        shown = (lambda name: self.shown(name, stamp)) if self.shown else None
        return self.enhancement.enhance(frames, rows, shown)

    def smooth(self, raw: dict[str, CameraFrame], frames: dict[str, CameraFrame],
               enhanced: tuple[str, ...]) -> dict[str, CameraFrame]:
        return self.enhancement.smooth(raw, frames, enhanced) if self.enhancement else frames

    @staticmethod
    def frame_rows(views: ScanViews, frames: dict[str, CameraFrame]) -> dict[str, tuple[int, int]]:
        """Per camera, the band of its frame that the scan's points land in (`band_rows`, in the frame's rows:
        the camera's scaled to it): all that fusion samples, so all that needs enhancing."""
        out = {}
        for name, seen in zip(views.cameras, views.seen):
            if name not in frames:
                continue
            frame = frames[name]
            if (rows := band_rows(rescaled_pixels(seen.v, frame.scale), frame.image.shape[0])) is not None:
                out[name] = rows
        return out

    def run(self) -> Iterator[Coloured]:
        """Every rotation, coloured and mapped, in order. With odometry, a rotation is coloured on its own
        thread while the next one registers (in KISS-ICP's own process) and is tracked; what each stage sees
        is what it would see one rotation at a time (the trajectory up to its own rotation), and the caller
        is given each rotation while no other is being coloured (the map holds the rotations given so far)."""
        clock = _Clock()
        colouring = ThreadPoolExecutor(1, thread_name_prefix=COLOURING_THREAD_PREFIX)
        pending: Future | None = None  # the last rotation, being coloured
        self.streams.grey_scale = self.odometry.grey_scale if self.odometry is not None else None
        try:
            for rotation in self.streams.rotations(resolved=False):
                stage_ms = {"read_sync": clock.lap_ms()}
                if self.options is None:  # the beam spacing as this recording's LiDAR spun
                    self.options = options_for_scan(rotation.scan)
                if self.odometry is None:
                    rotation.resolve()
                    stage_ms["decode_sync"] = clock.lap_ms()
                    views = self.views(rotation.scan, rotation.frames, None)
                    _lap_if(stage_ms, "views", clock, views is not None)
                    yield self._logged(self._finished(Coloured(None, None, rotation, np.eye(4), {}, stage_ms=stage_ms),
                                                      None, None, views))
                    clock.lap_ms()
                    continue
                self.odometry.begin(rotation.scan)
                self.odometry.remember()  # the last rotation's corners, found while this scan registers
                pose = self.odometry.finish(lambda r=rotation: r.resolve().motion_frames)
                world = self.odometry.world_points(rotation.scan)  # (deskewed: the map takes them)
                stage_ms["odometry"] = clock.lap_ms()
                rotation.resolve()
                self.streams.still = self.still(rotation.frames)  # for the next rotation's frames
                stage_ms["decode_sync"] = clock.lap_ms()
                poses = self.odometry.trajectory.since(_earliest(rotation))
                # (found on this thread: in the dark the colouring thread is the slower one)
                views = self.views(rotation.scan, rotation.frames, poses)
                _lap_if(stage_ms, "views", clock, views is not None)
                if pending is not None:
                    done = pending.result()
                    stage_ms["colouring_wait"] = clock.lap_ms()  # (this thread idle until the last one was coloured)
                    yield self._logged(done)
                    clock.lap_ms()
                # (the coloured scan, its stats and the frames used are `_colour`'s to fill in)
                result = Coloured(None, None, rotation, pose, {}, stage_ms=stage_ms, odometry=self.odometry.step)
                pending = colouring.submit(self._finished, result, poses, world, views)
            if pending is not None:
                yield self._logged(pending.result())
        finally:
            colouring.shutdown(wait=True, cancel_futures=True)
            if self.odometry is not None:
                self.odometry.close()

    def _logged(self, result: Coloured) -> Coloured:
        """`result`, its colouring's problem lines added to the recording's here, on the thread that reads
        the recording (so that they come in one order every time)."""
        for line in result.problems:
            if line not in self.streams.problems:
                self.streams.problems.append(line)
        return result

    def views(self, scan: Scan, frames: dict[str, CameraFrame], poses: Trajectory | None) -> ScanViews | None:
        """The cameras' views of the scan where the exposure balance or the enhancement needs them before
        fusion (which then takes them too), else None (fusion finds its own); `poses`: the trajectory up to
        the scan, None for a still rig."""
        if not self.colouring or not (self._balancing(frames) or self._dark(frames)):
            return None
        cams = [c for c in self.rig.cameras if c.calibrated]
        return scan_views(scan, cams, self.options, frame_stamps(cams, frames), poses, workers=workers_for(len(scan)))

    def _balancing(self, frames: dict[str, CameraFrame]) -> bool:
        return self.exposure_step and any(exposure_product(f) is None for f in frames.values())

    def _dark(self, frames: dict[str, CameraFrame]) -> bool:
        return self.enhancement is not None and any(self.enhancement.wanted(f) for f in frames.values())

    def _finished(self, result: Coloured, poses: Trajectory | None, world: np.ndarray | None,
                  views: ScanViews | None) -> Coloured:
        return self._colour(result, poses, world, views) if self.colouring else result

    def _colour(self, result: Coloured, poses: Trajectory | None, world: np.ndarray | None,
                views: ScanViews | None) -> Coloured:
        """Colour correction, enhancement, smoothing, fusion and the map for a rotation whose pose is known
        (`poses`: the trajectory up to it; `world`: its points in the world, else as scanned; `views`: the
        cameras' views where they were found beforehand, `Pipeline.views`)."""
        clock = _Clock()
        rig, rotation = self.rig, result.rotation
        scan = rotation.scan
        colours = self.colours(rotation.frames)
        clock.lap("colour")
        rows = self.frame_rows(views, rotation.frames) if views is not None and self._dark(rotation.frames) else None
        problems: list[str] = []
        if self._balancing(rotation.frames):
            colours, problems = self.balanced(scan, rotation.frames, colours, views, poses)
            clock.lap("balance")
        frames, enhanced = self.enhance(rotation.frames, rows, scan.stamp)
        for name in enhanced:
            colours[name] = FrameColour.for_camera(rig.camera(name))
        clock.lap("enhance")
        frames = self.smooth(rotation.frames, frames, enhanced)
        clock.lap("smooth")
        coloured, stats = colourise(scan, rig.cameras, frames, colour=colours, poses=poses, options=self.options,
                                    blur_threshold=rig.fusion.blur_threshold, views=views)
        clock.lap("fusion")
        if self.colour_map is not None:
            self.colour_map.update(scan.xyz if world is None else world, coloured.rgb, coloured.coloured,
                                   coloured.camera, coloured.score)
            clock.lap("map")
        whole = self.enhancement.whole if enhanced else ()
        return replace(result, scan=coloured, stats=stats, frames=frames, enhanced=enhanced, whole=whole,
                       stage_ms={**result.stage_ms, **clock.ms}, problems=tuple(problems))


def _earliest(rotation: Rotation) -> float:
    """The earliest time the colouring of `rotation` asks the trajectory about: its first point or frame."""
    return min([float(rotation.scan.time.min()), *(f.stamp for f in rotation.frames.values())]) \
        if len(rotation.scan) else rotation.scan.stamp


def _lap_if(stage_ms: dict[str, float], stage: str, clock: _Clock, did: bool) -> None:
    """The time since the clock's last lap as `stage`'s, where the stage did anything."""
    ms = clock.lap_ms()
    if did:
        stage_ms[stage] = ms


class _Clock:
    def __init__(self) -> None:
        self.t = time.perf_counter()
        self.ms: dict[str, float] = {}

    def lap(self, name: str) -> None:
        self.ms[name] = self.lap_ms()

    def lap_ms(self) -> float:
        now = time.perf_counter()
        ms, self.t = (now - self.t) * 1e3, now
        return ms

