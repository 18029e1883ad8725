"""The replay's Rerun file: what a reviewer opens, laid out by a default blueprint so it opens ready.

Entities (the LiDAR frame is the rig frame; `world` is the map frame, z up):
- `world/map`: the coloured voxel map, refreshed every `map_every_s` and at the end;
- `world/trajectory`: the rig's path so far;
- `world/rig`: the rig's pose per rotation; under it `lidar/scan` (the coloured rotation), `lidar/by_camera`
  (each point in the colour of the camera that coloured it, like the paper's Figure 10), `lidar/raw`
  (intensity colours, `--full` only, hidden by default) and one entity per camera with its mounting
  (`Transform3D`), its `Pinhole` and its `image` (the JPEG as recorded) and `enhanced` frames;
- `plots/…`: coloured / occluded share, brightness before and after enhancement and the blur score per
  camera, time per stage, and the odometry: what each scan constrains, the cameras' tracks and how far
  they moved the pose (with a `log` line whenever the odometry falls back to the LiDAR alone or back).
Timelines: `sensor_time` (the host clock) and `rotation`.

Review files stay small enough to mail (`ReviewSizes`): camera frames at a reduced rate, scans decimated,
the map at voxel resolution and refreshed sparingly, plots in full; `full=True` keeps everything.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calib.rig import Rig
from calib.types import CameraFrame, ColouredScan
from mapping.colour_map import MapPoints
from mapping.odometry import OdometryStep

CAMERA_COLOURS = np.array([[230, 25, 75], [60, 180, 75], [0, 130, 200], [245, 130, 48], [145, 30, 180],
                           [70, 240, 240], [240, 50, 230], [210, 245, 60]], np.uint8)
UNCOLOURED = np.array([90, 90, 90], np.uint8)
TRAJECTORY_POINTS = 2000


@dataclass(frozen=True)
class ReviewSizes:
    """How much of a replay goes into the file: review defaults keep ~30 MB per minute of recording."""

    scan_every: int = 10  # log every n-th rotation's coloured scan
    by_camera_every: int = 30  # and its by-camera colours
    scan_stride: int = 4  # every n-th point of those
    image_every_s: float = 4.0  # each camera's recorded JPEG at most this often
    map_every_s: float = 60.0
    trajectory_every: int = 50
    raw_scans: bool = False

    @staticmethod
    def full() -> ReviewSizes:
        return ReviewSizes(scan_every=1, by_camera_every=1, scan_stride=1, image_every_s=0.0, map_every_s=5.0,
                           trajectory_every=10, raw_scans=True)


def blueprint(rig: Rig):
    """3-D view of the map and the rig, the cameras' views, and the plots."""
    import rerun.blueprint as rrb

    cams = [c.name for c in rig.cameras if c.calibrated]
    views_2d = [rrb.Spatial2DView(origin=f"/world/rig/{name}", name=name,
                                  contents=["+ $origin/**", "- $origin/enhanced"]) for name in cams]
    three_d = rrb.Tabs(
        rrb.Spatial3DView(origin="/world", name="map and scan",
                          contents=["+ /world/**", "- /world/rig/lidar/raw", "- /world/rig/lidar/by_camera"]),
        rrb.Spatial3DView(origin="/world", name="by camera",
                          contents=["+ /world/rig/lidar/by_camera", "+ /world/trajectory", "+ /world/rig/*"]),
    )
    plots = rrb.Tabs(
        rrb.TimeSeriesView(origin="/plots/share", name="coloured %"),
        rrb.TimeSeriesView(origin="/plots/brightness", name="brightness"),
        rrb.TimeSeriesView(origin="/plots/blur", name="blur score"),
        rrb.TimeSeriesView(origin="/plots/time", name="time per stage (ms)"),
        rrb.TimeSeriesView(origin="/plots/odometry", name="odometry"),
    )
    right = rrb.Vertical(rrb.Grid(*views_2d) if views_2d else rrb.TextLogView(origin="/log"), plots,
                         row_shares=[3, 2])
    return rrb.Blueprint(rrb.Horizontal(three_d, right, column_shares=[3, 2]),
                         rrb.BlueprintPanel(state="expanded"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="collapsed"))


class ReplayLog:
    """Writes a replay into one `.rrd` file, rotation by rotation."""

    def __init__(self, path: Path, rig: Rig, recording_id: str, sizes: ReviewSizes = ReviewSizes()) -> None:
        import rerun as rr

        self.rr = rr
        self.rig = rig
        self.sizes = sizes
        self.stream = rr.RecordingStream("litmap", recording_id=recording_id)
        self.stream.save(str(path), default_blueprint=blueprint(rig))
        self._last_image: dict[str, float] = {}
        self._odometry_mode = ""
        self._last_map = -np.inf
        self._trajectory: list[np.ndarray] = []
        s = self.stream
        s.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for cam in rig.cameras:
            if not cam.calibrated:
                continue
            pose = cam.T_lidar_cam
            s.log(f"world/rig/{cam.name}", rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]), static=True)
            s.log(f"world/rig/{cam.name}", rr.Pinhole(image_from_camera=cam.K, resolution=[cam.width, cam.height],
                                                       camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.3),
                  static=True)
        s.log("log", rr.TextLog(f"replay of {recording_id} with cameras {', '.join(c.name for c in rig.cameras)}"),
              static=True)

    def rotation(self, index: int, stamp: float, pose: np.ndarray, coloured: ColouredScan,
                 jpegs: dict[str, bytes], stats: dict[str, float], brightness: dict[str, tuple[float, float]],
                 blur: dict[str, float], stage_ms: dict[str, float], enhanced: dict[str, CameraFrame],
                 odometry: OdometryStep | None = None) -> None:
        rr, s, sz = self.rr, self.stream, self.sizes
        s.set_time("rotation", sequence=index)
        s.set_time("sensor_time", timestamp=stamp)
        s.log("world/rig", rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
        self._trajectory.append(pose[:3, 3].copy())
        if index % sz.trajectory_every == 0 or len(self._trajectory) < 3:
            self._log_trajectory()
        scan, keep = coloured.scan, slice(None, None, sz.scan_stride)
        if index % sz.scan_every == 0:
            rgb = np.where(coloured.coloured[keep, None], coloured.rgb[keep], UNCOLOURED)
            s.log("world/rig/lidar/scan", rr.Points3D(scan.xyz[keep], colors=rgb, radii=0.02))
            if sz.raw_scans:
                from .review import intensity_colours

                s.log("world/rig/lidar/raw", rr.Points3D(scan.xyz, colors=intensity_colours(scan.intensity),
                                                         radii=0.015))
        if index % sz.by_camera_every == 0:
            cam = coloured.camera[keep]
            by_cam = np.where(cam[:, None] >= 0, CAMERA_COLOURS[np.maximum(cam, 0) % len(CAMERA_COLOURS)],
                              UNCOLOURED)
            s.log("world/rig/lidar/by_camera", rr.Points3D(scan.xyz[keep], colors=by_cam, radii=0.02))
        for name, jpeg in jpegs.items():
            if self.image_due(name, stamp):
                s.log(f"world/rig/{name}/image", rr.EncodedImage(contents=jpeg, media_type="image/jpeg"))
                if name in enhanced:  # (at its camera's size, so that it lies under its pinhole as the JPEG does)
                    cam = self.rig.camera(name)
                    image = enhanced[name].image_at(cam.width, cam.height)
                    s.log(f"world/rig/{name}/enhanced", rr.Image(image, color_model="BGR").compress(85))
                self._last_image[name] = stamp
        for key, value in stats.items():
            s.log(f"plots/share/{key}", rr.Scalars(value))
        for name, (raw, out) in brightness.items():
            s.log(f"plots/brightness/{name}/raw", rr.Scalars(raw))
            s.log(f"plots/brightness/{name}/enhanced", rr.Scalars(out))
        for name, score in blur.items():
            s.log(f"plots/blur/{name}", rr.Scalars(score))
        for stage, ms in stage_ms.items():
            s.log(f"plots/time/{stage}", rr.Scalars(ms))
        if odometry is not None:
            self._odometry(odometry)

    def image_due(self, name: str, stamp: float) -> bool:
        """Whether camera `name`'s images of the rotation at `stamp` go into the file."""
        return stamp - self._last_image.get(name, -np.inf) >= self.sizes.image_every_s

    def _odometry(self, step: OdometryStep) -> None:
        """What the scan constrains (the translation eigenvalues' shares), the cameras' tracks and how far
        they moved the pose; a log line whenever the odometry changes how it works."""
        rr, s = self.rr, self.stream
        for name, share in zip(("weakest", "middle", "strongest"), step.constraints.shares):
            s.log(f"plots/odometry/share/{name}", rr.Scalars(float(share)))
        s.log("plots/odometry/tracks", rr.Scalars(float(step.tracks)))
        s.log("plots/odometry/camera_correction_mm", rr.Scalars(1e3 * step.correction_m))
        mode = (step.source, step.held)
        if mode != self._odometry_mode:
            self._odometry_mode = mode
            s.log("log", rr.TextLog(f"odometry: {step.line()}"))

    def _log_trajectory(self) -> None:
        """The path so far, thinned to at most `TRAJECTORY_POINTS` (the file must not grow with its square)."""
        path = np.array(self._trajectory)
        if len(path) > TRAJECTORY_POINTS:
            path = path[np.linspace(0, len(path) - 1, TRAJECTORY_POINTS).astype(int)]
        self.stream.log("world/trajectory", self.rr.LineStrips3D([path], colors=[[255, 200, 0]], radii=0.02))

    def map_due(self, stamp: float) -> bool:
        return stamp - self._last_map >= self.sizes.map_every_s

    def map(self, stamp: float, points: MapPoints) -> None:
        """Log the map (when `map_due`, and at the end)."""
        rr = self.rr
        self._last_map = stamp
        rgb = np.where(points.coloured[:, None], points.rgb, UNCOLOURED)
        self.stream.log("world/map", rr.Points3D(points.xyz, colors=rgb, radii=0.03))

    def message(self, text: str, level: str = "INFO") -> None:
        self.stream.log("log", self.rr.TextLog(text, level=level))

    def close(self) -> None:
        if self._trajectory:
            self._log_trajectory()
        self.stream.flush()
        self.stream.disconnect()
