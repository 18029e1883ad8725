"""What calibration reads from a recording: rotations, holds, averaged hold frames, camera frames by topic.

`calib` works on arrays and never opens a recording; this module does the reading for `litmap calib …`:
the rotations on the host clock (`RecordingStreams`), the holds (`calib.lidar_motion`), each camera's frames
during each hold averaged, and the visibility of LiDAR points from a camera (`fusion.colourise.camera_view`,
the same occlusion test colouring uses).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from calib.camera import brightness
from calib.extrinsics import Capture, HoldCapture, check_dark
from calib.lidar_motion import MIN_HOLD_S, distinct, find_holds, hold_points, odometry, refine_hold_poses, scan_steps
from calib.rig import CameraConfig, Rig
from calib.surfaces import floor_and_ceiling, still_view
from calib.types import Scan

from .streams import RecordingStreams

HOLD_MARGIN_S = (0.15, 0.05)  # frames this close to a hold's start (end) may still carry motion blur
MAX_FRAMES_PER_HOLD = 8


def read_scans(path: Path, rig: Rig | None) -> tuple[RecordingStreams, list[Scan]]:
    streams = RecordingStreams(path, rig=rig)
    return streams, list(streams.scans())


def camera_frames(path: Path, camera: str) -> Iterator[tuple[float, bytes, float | None]]:
    """(stamp, JPEG, exposure time × gain) of every frame of one camera, in recording order."""
    from fusion.colour import exposure_times_gain
    from recorder.recording import RecordingReader

    with RecordingReader(path) as reader:
        if camera not in reader.cameras():
            have = ", ".join(reader.cameras()) or "none"
            raise ValueError(f"{path}: no frames of camera {camera!r} (cameras with frames: {have})")
        exposures = {m.stamp_ns: exposure_times_gain(m.exposure_s, m.gain) for m in reader.exposures(camera)}
        for m in reader.images(camera):
            yield m.stamp_ns * 1e-9, m.data, exposures.get(m.stamp_ns)


def sampled_brightness(path: Path, cameras: list[str], every: int = 30, per_camera: int = 20
                       ) -> dict[str, list[float]]:
    """Mean brightness of every `every`-th frame of each camera (about one a second), at most `per_camera`."""
    from recorder.recording import RecordingReader

    out: dict[str, list[float]] = {c: [] for c in cameras}
    seen = dict.fromkeys(cameras, -1)
    with RecordingReader(path) as reader:
        for m in reader.images():
            levels = out.get(m.camera)
            if levels is None:
                continue
            seen[m.camera] += 1
            if len(levels) >= per_camera or seen[m.camera] % every:
                continue
            img = cv2.imdecode(np.frombuffer(m.data, np.uint8), cv2.IMREAD_REDUCED_COLOR_4)
            if img is not None:
                levels.append(brightness(img))
    return out


def hold_images(path: Path, holds, cameras: list[str], latency_s: dict[str, float] | None = None
                ) -> list[HoldCapture]:
    """Per hold, each camera's frames inside it (minus the margins) averaged, up to MAX_FRAMES_PER_HOLD; a
    frame's time is its stamp less its camera's `latency_s` (the rig's)."""
    from recorder.recording import RecordingReader

    sums: dict[tuple[str, int], np.ndarray] = {}
    counts: dict[tuple[str, int], int] = {}
    latency = latency_s or {}
    with RecordingReader(path) as reader:
        for m in reader.images():
            if m.camera not in cameras:
                continue
            t = m.stamp_ns * 1e-9 - latency.get(m.camera, 0.0)
            for h in holds:
                if h.t0 + HOLD_MARGIN_S[0] <= t <= h.t1 - HOLD_MARGIN_S[1]:
                    key = (m.camera, h.index)
                    if counts.get(key, 0) >= MAX_FRAMES_PER_HOLD:
                        break
                    img = cv2.imdecode(np.frombuffer(m.data, np.uint8), cv2.IMREAD_COLOR)
                    if img is None:
                        break
                    sums[key] = sums.get(key, 0) + img.astype(np.float32)
                    counts[key] = counts.get(key, 0) + 1
                    break
    out = []
    for h in holds:
        imgs = {c: np.clip(sums[(c, h.index)] / counts[(c, h.index)] + 0.5, 0, 255).astype(np.uint8)
                for c in cameras if (c, h.index) in sums}
        out.append(HoldCapture(h, imgs, {c: counts[(c, h.index)] for c in cameras if (c, h.index) in counts}))
    return out


def read_capture(path: Path, rig: Rig | None = None, progress: Callable[[str], None] | None = None) -> Capture:
    """The calibration capture of a recording (see the module docstring)."""
    say = progress or (lambda _m: None)
    seconds = {}
    t0 = time.perf_counter()
    streams, scans = read_scans(path, rig)
    rig = streams.rig
    seconds["read"] = time.perf_counter() - t0
    if len(scans) < 3:
        raise ValueError(f"{path}: only {len(scans)} LiDAR rotations; a calibration capture needs the rig still, "
                         f"then moved between holds, for 10–20 s")
    names = [c.name for c in rig.cameras if c.K is not None and c.D is not None]
    check_dark(sampled_brightness(path, names), rig.fusion.dark_threshold)  # refused before the odometry
    t0 = time.perf_counter()
    say(f"LiDAR odometry over {len(scans)} rotations (KISS-ICP, then point-to-plane)")
    guess = odometry(scans)
    poses = scan_steps(scans, guess)
    stamps = np.array([s.stamp for s in scans])
    all_holds = find_holds(stamps, poses)
    holds = distinct(all_holds)
    moving = float(stamps[-1] - stamps[0]) - sum(h.duration for h in all_holds)
    seconds["odometry"] = time.perf_counter() - t0
    span = float(stamps[-1] - stamps[0])
    if not holds and span < 2 * MIN_HOLD_S:
        raise ValueError(f"{path}: only {span:.1f} s of LiDAR rotations; a calibration capture needs the rig "
                         f"still for a few seconds, then moved between holds, for 10–20 s")
    if not holds:
        raise ValueError(f"{path}: the rig never stood still for {MIN_HOLD_S} s; hold it still for a few seconds "
                         f"at the start and 1 s after each move")
    t0 = time.perf_counter()
    xyz, ring, az, _i = hold_points(scans, holds[0])
    still = still_view(xyz, ring, az)
    planes = floor_and_ceiling(still.surfaces)
    refine_hold_poses(scans, holds, still.surfaces)
    seconds["lidar_map"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    say(f"{len(holds)} holds; averaging their frames")
    captured = hold_images(path, holds, names, rig.latencies)
    seconds["frames"] = time.perf_counter() - t0
    return Capture(rig, scans, captured, still, planes, max(moving, 0.0), seconds)


def visibility(camera: CameraConfig, scan: Scan) -> np.ndarray:
    """Points of `scan` the camera sees (in view and not hidden behind a nearer surface)."""
    from fusion.colourise import camera_view, options_for_scan

    return camera_view(scan, camera, options_for_scan(scan)).visible


def with_camera(rig: Rig, camera: CameraConfig) -> Rig:
    """The rig with one camera replaced (by name) or added."""
    if any(c.name == camera.name for c in rig.cameras):
        return replace(rig, cameras=tuple(camera if c.name == camera.name else c for c in rig.cameras))
    return replace(rig, cameras=rig.cameras + (camera,))
