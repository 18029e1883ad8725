"""`litmap replay`: a recording in, a coloured map and a ready-to-review `.rrd` out, with a summary.

Streams the recording rotation by rotation (memory does not grow with its length: frames are held only
around the rotation being coloured, the map grows with the place, not with time) through
`pipeline.Pipeline`, logs each rotation (`rrd.ReplayLog`) and exports the map and trajectory at the end.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from calib.rig import Rig

from .export import TRAJECTORY_SUFFIXES, write_map, write_tum
from .pipeline import Coloured, Pipeline
from .rrd import ReplayLog, ReviewSizes
from .source import SourceError
from .streams import REPLAY_RESOLUTION


@dataclass
class ReplaySummary:
    rotations: int = 0
    points: int = 0
    coloured: int = 0
    occluded: int = 0
    frames_used: int = 0
    frames_blurred: int = 0
    frames_missing: int = 0
    frames_enhanced: int = 0
    frame_resolution: str = ""  # the resolution camera frames were read at (`streams.RESOLUTIONS`)
    skipped_messages: int = 0
    map_points: int = 0
    trajectory_m: float = 0.0
    rotations_with_cameras: int = 0  # rotations whose pose the cameras helped find (degenerate scans)
    # the LiDAR's own clock against the host's receive stamps, fitted over the whole recording (None: too few
    # packets for a fit, and the points are timed by their receive stamps)
    clock_offset_ms: float | None = None
    clock_drift_ppm: float | None = None
    clock_scatter_ms: float | None = None  # how far the earliest arrivals scatter about the fitted line (RMS)
    recording_s: float = 0.0
    wall_s: float = 0.0
    stage_ms: dict[str, float] = field(default_factory=dict)  # total per stage
    rrd_bytes: int = 0
    exports: list[Path] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def rrd_mb_per_min(self) -> float:
        return self.rrd_bytes / 1e6 / max(self.recording_s / 60.0, 1e-9)

    @property
    def realtime(self) -> float:
        return self.recording_s / self.wall_s if self.wall_s else 0.0

    def as_dict(self) -> dict:
        """Every figure of the summary (what `litmap replay --json` prints)."""
        from dataclasses import asdict

        d = asdict(self)
        d["exports"] = [str(p) for p in self.exports]
        d["realtime"] = self.realtime
        d["rrd_mb_per_min"] = self.rrd_mb_per_min
        return d

    def table(self) -> str:
        per = max(self.rotations, 1)
        mb_min = self.rrd_mb_per_min
        rows = [
            ("rotations", f"{self.rotations}"),
            ("points", f"{self.points:,}"),
            ("coloured", f"{100 * self.coloured / max(self.points, 1):.2f} %"),
            ("occluded (left uncoloured)", f"{100 * self.occluded / max(self.points, 1):.2f} %"),
            ("frames used / blurred / missing", f"{self.frames_used} / {self.frames_blurred} / {self.frames_missing}"),
            ("frames enhanced", f"{self.frames_enhanced}"),
            ("frames read at", "half their size (--resolution full: as recorded)" if self.frame_resolution == "half"
             else "their recorded size"),
            ("damaged messages skipped", f"{self.skipped_messages}"),
            ("map points (voxels)", f"{self.map_points:,}"),
            ("trajectory", f"{self.trajectory_m:.2f} m"),
            ("odometry: LiDAR + cameras", f"{self.rotations_with_cameras} of {self.rotations} rotations"),
            ("LiDAR clock", "receive stamps (too few packets for a clock fit)" if self.clock_offset_ms is None else
             f"{self.clock_offset_ms:+.2f} ms ahead of the host's, {self.clock_drift_ppm:+.1f} ppm fast "
             f"(scatter {self.clock_scatter_ms:.2f} ms)"),
            ("recording / replay time", f"{self.recording_s:.1f} s / {self.wall_s:.1f} s"),
            ("real-time factor", f"{self.realtime:.2f}×"),
            (".rrd size", f"{self.rrd_bytes / 1e6:.1f} MB ({mb_min:.1f} MB per minute of recording)"),
        ]
        rows += [(f"time per rotation: {stage}", f"{ms / per:.1f} ms") for stage, ms in self.stage_ms.items()]
        width = max(len(k) for k, _ in rows)
        return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def replay_recording(paths: Sequence[Path], out: Path, *, rig: Rig | None = None, model: str | None = None,
                     start_s: float | None = None, end_s: float | None = None, full: bool = False,
                     exports: Sequence[Path] = (), enhance: str = "auto",
                     resolution: str = REPLAY_RESOLUTION,
                     progress: Callable[[float, float, float], None] | None = None,
                     observe: Callable[[Coloured], None] | None = None) -> ReplaySummary:
    """Replay `paths` (one recording, or its split files in order) into `out` (.rrd); `observe` sees every
    coloured rotation (the demo scores them against the simulator's truth)."""
    import time

    start = time.perf_counter()
    pipeline = Pipeline.open(list(paths), rig, model, start_s=start_s, end_s=end_s, enhance=enhance,
                             resolution=resolution)
    rig = pipeline.rig
    summary = ReplaySummary(frame_resolution=resolution)
    if not rig.cameras and not pipeline.streams.problems:  # (a capture without a rig says so itself)
        summary.warnings.append("the rig has no cameras: the map is geometry only")
    elif rig.cameras and not any(c.calibrated for c in rig.cameras):
        summary.warnings.append("no camera of the rig has intrinsics and a mounting: the map is geometry only "
                                "(calibrate the rig first)")
    used: dict[str, int] = {}
    why_not: dict[str, str] = {}
    log = ReplayLog(out, rig, Path(paths[0]).stem, ReviewSizes.full() if full else ReviewSizes())
    pipeline.shown = log.image_due  # the enhanced frames the file shows are made whole
    first = last = None
    try:
        for step in pipeline.run():
            if observe is not None:
                observe(step)
            r = step.rotation
            first = r.scan.stamp if first is None else first
            last = r.scan.stamp
            summary.rotations += 1
            summary.points += step.stats.points
            summary.coloured += step.stats.coloured
            summary.occluded += step.stats.occluded
            summary.frames_used += len(r.frames)
            summary.frames_blurred += r.blurred
            summary.frames_enhanced += len(step.enhanced)
            summary.frames_missing += sum(1 for why in r.missing.values() if why != "blurred")
            summary.rotations_with_cameras += step.odometry is not None and step.odometry.source == "lidar+cameras"
            for name in r.frames:
                used[name] = used.get(name, 0) + 1
            why_not.update(r.missing)
            for stage, ms in step.stage_ms.items():
                summary.stage_ms[stage] = summary.stage_ms.get(stage, 0.0) + ms
            t0 = time.perf_counter()
            jpegs = r.jpegs
            bright = {}
            for n, raw in r.frames.items():
                used_frame = step.frames.get(n, raw)
                bright[n] = (raw.brightness, used_frame.brightness)
            blur = {n: f.sharpness for n, f in r.frames.items() if f.sharpness is not None}
            share = {"coloured": 100 * step.stats.share("coloured"), "occluded": 100 * step.stats.share("occluded")}
            log.rotation(r.scan.index, r.scan.stamp, step.pose, step.scan, jpegs, share, bright, blur,
                         step.stage_ms, {n: step.frames[n] for n in step.whole}, step.odometry)
            if pipeline.colour_map is not None and log.map_due(r.scan.stamp):
                log.map(r.scan.stamp, pipeline.colour_map.points())
            summary.stage_ms["log"] = summary.stage_ms.get("log", 0.0) + (time.perf_counter() - t0) * 1e3
            if progress is not None:
                progress(last - first, time.perf_counter() - start, pipeline.streams.duration_s)
        if not summary.rotations:
            asked = [f"{o} {v:g} s" for o, v in (("--start", start_s), ("--end", end_s)) if v is not None]
            window = f" in the window asked for ({', '.join(asked)})" if asked else ""
            why = f" ({pipeline.streams.problems[0]})" if pipeline.streams.problems else ""
            raise SourceError(f"{Path(paths[0])}: no LiDAR rotation to replay{window}{why}; nothing was written")
        if pipeline.colour_map is not None:
            points = pipeline.colour_map.points()
            log.map(last, points)
            summary.map_points = len(points.xyz)
            for path in exports:
                if Path(path).suffix.lower() in TRAJECTORY_SUFFIXES:
                    traj = pipeline.odometry.trajectory
                    summary.exports.append(write_tum(traj.times, traj.poses, Path(path)))
                else:
                    summary.exports.append(write_map(points, Path(path)))
        summary.warnings += pipeline.streams.problems
        for cam in rig.cameras:
            if cam.calibrated and not used.get(cam.name) and summary.rotations:
                summary.warnings.append(f"{cam.name}: coloured nothing ({why_not.get(cam.name, 'no frames')})")
    finally:
        log.close()
    summary.skipped_messages = pipeline.streams.skipped_messages
    clock = pipeline.streams.clock
    if clock is not None:
        summary.clock_offset_ms, summary.clock_drift_ppm = clock.offset_s * 1e3, clock.drift_ppm
        summary.clock_scatter_ms = clock.residual_s * 1e3
    if pipeline.odometry is not None:
        summary.trajectory_m = pipeline.odometry.trajectory.length_m()
    summary.recording_s = (last - first + 0.1) if first is not None else 0.0
    summary.wall_s = time.perf_counter() - start
    summary.rrd_bytes = Path(out).stat().st_size if Path(out).exists() else 0
    return summary
