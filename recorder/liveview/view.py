"""What the live view shows, logged to a Rerun stream: the latest rotation, thumbnails, plots, a log.

`LiveView.handle` takes the recorder's frames (`protocol`) and logs them; it is the view process's whole
job apart from serving, so the benchmark measures its cost by feeding it a second of recording.
"""

from __future__ import annotations

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from recorder.velodyne import assemble_scans, get_model
from recorder.velodyne.packet import PACKET_SIZE

from .layout import DIAGNOSTICS, PLOTS, SCAN, TIMELINE, WORLD, camera_entity, intensity_colours
from .protocol import DIAGNOSTICS as DIAGNOSTICS_FRAME
from .protocol import (
    IMAGE,
    MAX_SCAN_POINTS,
    PACKETS,
    PLOT_DISK_FREE,
    PLOT_DROPPED,
    PLOT_FPS,
    PLOT_LOST,
    PLOT_PACKETS,
    PLOT_WRITE,
    STATS,
    STATS_TIME,
)

APP_ID = "litmap_live"
# the plots, one view each, logged below PLOTS under their stats key (per-camera ones under key/<camera>)
PLOT_TITLES = {PLOT_PACKETS: "LiDAR packets/s", PLOT_LOST: "packets lost (total)", PLOT_FPS: "camera fps",
               PLOT_DROPPED: "frames dropped (total)", PLOT_DISK_FREE: "disk free (GB)",
               PLOT_WRITE: "written (MB/s)"}
_LEVELS = {0: rr.TextLogLevel.INFO, 1: rr.TextLogLevel.WARN, 2: rr.TextLogLevel.ERROR, 3: rr.TextLogLevel.WARN}


def plot_entity(plot: str, camera: str | None = None) -> str:
    return f"{PLOTS}/{plot}" + (f"/{camera}" if camera else "")


def blueprint(cameras: list[str]) -> rrb.Blueprint:
    """Opens ready: the rotation and the log on the left, thumbnails and the last two minutes of plots
    on the right, side panels folded away."""
    recent = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.cursor_relative(seconds=-120.0),
                                  end=rrb.TimeRangeBoundary.cursor_relative())
    plots = [rrb.TimeSeriesView(origin=plot_entity(p), name=title, time_ranges=recent)
             for p, title in PLOT_TITLES.items()]
    thumbs = [rrb.Spatial2DView(origin=camera_entity(c), name=c) for c in cameras]
    right = [rrb.Grid(*thumbs, grid_columns=2)] if thumbs else []
    right.append(rrb.Grid(*plots, grid_columns=3))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial3DView(origin=WORLD, name="LiDAR, latest rotation"),
                         rrb.TextLogView(origin=DIAGNOSTICS, name="diagnostics"), row_shares=[3, 1]),
            rrb.Vertical(*right, row_shares=[3, 2] if thumbs else None),
            column_shares=[1, 1],
        ),
        collapse_panels=True,
    )


def latest_rotation(raw: np.ndarray, stamps_s: np.ndarray, model_name: str) -> tuple[np.ndarray, np.ndarray,
                                                                                      float] | None:
    """(xyz, intensity, stamp) of the last complete rotation in a window of packets, decimated to at
    most MAX_SCAN_POINTS. The window's first scan is complete (a scan ends when the azimuth comes back
    to where it began); its last is cut by the window, so it is shown only when it is the only one."""
    shown = []
    for scan in assemble_scans(raw, stamps_s, get_model(model_name)):
        if len(scan):
            step = max(1, -(-len(scan) // MAX_SCAN_POINTS))
            shown = [*shown[-1:], (np.ascontiguousarray(scan.xyz[::step]), scan.intensity[::step].copy(),
                                   float(scan.stamp))]
    return shown[0] if shown else None


def warm_up() -> None:
    """Load (or compile) the decoder's kernels (the same for every model) before the first window
    arrives, so that window is not what waits for them."""
    from recorder.velodyne import synthetic_puck

    raw, stamps = synthetic_puck(0.25)
    latest_rotation(raw, stamps, "Puck Hi-Res")


class LiveView:
    """Logs the recorder's preview frames to `stream`; diagnostics only when a status changes."""

    def __init__(self, stream: rr.RecordingStream, model: str, cameras: list[str]) -> None:
        self.stream, self.model, self.cameras = stream, model, cameras
        self._diag: dict[str, tuple[int, str]] = {}
        self.logged = {PACKETS: 0, IMAGE: 0, STATS: 0, DIAGNOSTICS_FRAME: 0}
        stream.send_blueprint(blueprint(cameras))
        stream.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for plot, title in PLOT_TITLES.items():
            if plot in (PLOT_FPS, PLOT_DROPPED):
                for c in cameras:
                    stream.log(plot_entity(plot, c), rr.SeriesLines(names=c), static=True)
            else:
                stream.log(plot_entity(plot), rr.SeriesLines(names=title), static=True)

    def handle(self, kind: int, meta: dict, body: bytes) -> None:
        s = self.stream
        if kind == PACKETS:
            n = int(meta["n"])
            stamps = np.frombuffer(body, "<i8", n) * 1e-9
            raw = np.frombuffer(body, np.uint8, n * PACKET_SIZE, offset=8 * n).reshape(n, PACKET_SIZE)
            rotation = latest_rotation(raw, stamps, self.model)
            if rotation is None:
                return
            xyz, intensity, stamp = rotation
            s.set_time(TIMELINE, timestamp=stamp)
            s.log(SCAN, rr.Points3D(xyz, colors=intensity_colours(intensity), radii=rr.Radius.ui_points(2.0)))
        elif kind == IMAGE:
            s.set_time(TIMELINE, timestamp=int(meta["stamp_ns"]) * 1e-9)
            s.log(camera_entity(meta["camera"]), rr.EncodedImage(contents=body, media_type="image/jpeg"))
        elif kind == STATS:
            s.set_time(TIMELINE, timestamp=float(meta[STATS_TIME]))
            for plot in (PLOT_PACKETS, PLOT_LOST, PLOT_DISK_FREE, PLOT_WRITE):
                s.log(plot_entity(plot), rr.Scalars(float(meta[plot])))
            for plot in (PLOT_FPS, PLOT_DROPPED):
                for camera, value in meta[plot].items():
                    s.log(plot_entity(plot, camera), rr.Scalars(float(value)))
        elif kind == DIAGNOSTICS_FRAME:
            s.set_time(TIMELINE, timestamp=int(meta["stamp_ns"]) * 1e-9)
            for name, level, message in meta["status"]:
                if self._diag.get(name) != (level, message):
                    self._diag[name] = (level, message)
                    s.log(DIAGNOSTICS, rr.TextLog(f"{name}: {message}", level=_LEVELS.get(level, rr.TextLogLevel.INFO)))
        self.logged[kind] += 1
