"""A recording as the stages consume it: rotations on the host clock and, per rotation, a frame per camera.

The LiDAR's own clock is mapped onto the host's once, from all of the recording's packets (`fusion.clock`),
so point times and camera stamps share one time line. Camera frames are read alongside in time order and
held only around the rotation being coloured; each candidate frame is blur-scored from a reduced decode,
and only the frames a rotation uses are decoded in full. Memory stays bounded however long the recording.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from calib.lidar_models import SensorModel
from calib.rig import Rig, RigError, parse_rig
from calib.types import CameraFrame, Scan
from fusion.clock import SensorClock, fit_clock
from fusion.sync import BlurFilter, Candidate, blur_score, nearest_sharp, sweep_time
from recorder.recording import (
    META_RIG,
    METADATA_NAME,
    RecordingReader,
    camera_exposure_topic,
    camera_image_topic,
    camera_of_topic,
)
from recorder.recording.schemas import CAMERA_EXPOSURE, COMPRESSED_IMAGE, EXPOSURE_TOPIC_SUFFIX
from recorder.velodyne import PacketFields, sensor_time_s

from .source import LidarSource, SourceError, open_lidar

READ_AHEAD_S = 0.5  # frames are read this far past the rotation (their log time trails their capture)
KEEP_BEHIND_S = 1.0


def recording_rig(source: LidarSource) -> Rig:
    """The rig file a recording carries in its metadata."""
    text = source.metadata.get(METADATA_NAME, {}).get(META_RIG)
    if not text:
        raise SourceError(f"{source.path}: the recording carries no rig file; pass --rig rig.yaml")
    try:
        return parse_rig(text, f"{source.path} (its rig)")
    except RigError as err:
        raise SourceError(f"{err}; pass --rig rig.yaml") from None


def fit_recording_clock(source: LidarSource, model: SensorModel) -> SensorClock | None:
    """The sensor→host clock of a recording's data packets (None without enough packets)."""
    sensor, host = [], []
    for raw, stamps in source.batches():
        sensor.append(sensor_time_s(PacketFields(raw).timestamp, stamps))
        host.append(stamps)
    if not sensor or sum(len(s) for s in sensor) < 2:
        return None
    duration = float(model.firing_offsets_s(False)[-1, -1])
    return fit_clock(np.concatenate(sensor), np.concatenate(host), packet_duration_s=duration)


@dataclass
class FrameRecord:
    """A camera frame as read: capture stamp, JPEG bytes, exposure and gain when reported."""

    camera: str
    stamp: float
    jpeg: bytes
    exposure_s: float | None = None
    gain: float | None = None
    score: float | None = None  # blur score, computed when the frame first becomes a candidate
    sharp: bool = False  # the blur filter's verdict, given once, in capture order


@dataclass
class Rotation:
    """One rotation and the frame chosen for each camera; `missing` says why a camera has none."""

    scan: Scan
    frames: dict[str, CameraFrame]
    missing: dict[str, str] = field(default_factory=dict)
    blurred: int = 0  # candidate frames skipped as blurred


class CameraFrames:
    """Frames of the rig's cameras in capture order, read ahead of the rotation being coloured."""

    def __init__(self, path: Path, cameras: list[str]) -> None:
        self.reader = RecordingReader(path)
        have = set(self.reader.cameras())
        self.cameras = [c for c in cameras if c in have]
        topics = [camera_image_topic(c) for c in self.cameras] + [camera_exposure_topic(c) for c in self.cameras]
        self._messages = self.reader.decoded(topics) if self.cameras else iter(())
        self.buffers: dict[str, deque[FrameRecord]] = {c: deque() for c in self.cameras}
        self._exposures: dict[tuple[str, int], tuple[float, float]] = {}
        self._pending: dict[str, list[tuple[int, FrameRecord]]] = {c: [] for c in self.cameras}
        self.read_until = -np.inf
        self.done = not self.cameras

    def close(self) -> None:
        self.reader.close()

    def advance(self, until: float) -> None:
        """Read messages until one logged after `until` (host s)."""
        while not self.done and self.read_until <= until:
            item = next(self._messages, None)
            if item is None:
                self.done = True
                break
            msg, m = item
            self.read_until = msg.log_time_ns * 1e-9
            stamp_ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
            camera = camera_of_topic(msg.topic) or camera_of_topic(msg.topic, EXPOSURE_TOPIC_SUFFIX) or ""
            if msg.schema_name == COMPRESSED_IMAGE:
                record = FrameRecord(camera, stamp_ns * 1e-9, bytes(m.data))
                exp = self._exposures.pop((camera, stamp_ns), None)
                if exp is not None:
                    record.exposure_s, record.gain = exp
                else:
                    self._pending[camera].append((stamp_ns, record))
                self.buffers[camera].append(record)
            elif msg.schema_name == CAMERA_EXPOSURE:
                pending = self._pending[camera]
                for k, (ns, record) in enumerate(pending):
                    if ns == stamp_ns:
                        record.exposure_s, record.gain = float(m.exposure_s), float(m.gain)
                        del pending[k]
                        break
                else:
                    self._exposures[(camera, stamp_ns)] = (float(m.exposure_s), float(m.gain))
        for camera, pending in self._pending.items():  # exposures arrive with their frame, or never
            self._pending[camera] = [(ns, r) for ns, r in pending if ns * 1e-9 > self.read_until - 1.0]

    def drop_before(self, t: float) -> None:
        for buf in self.buffers.values():
            while buf and buf[0].stamp < t:
                buf.popleft()


class RecordingStreams:
    """Rotations of a recording with, for each, the sharp frame of every camera nearest its sweep time."""

    def __init__(self, path: str | Path, rig: Rig | None = None, model: str | None = None) -> None:
        self.path = Path(path)
        self.source = open_lidar(self.path)
        self.model, self.model_source = self.source.resolve_model(model)
        self.rig = rig if rig is not None else recording_rig(self.source)
        self.clock = fit_recording_clock(self.source, self.model)
        self.filters = {c.name: BlurFilter(self.rig.fusion.blur_threshold) for c in self.rig.cameras}

    def scans(self) -> Iterator[Scan]:
        """Rotations with point times and stamps on the host clock."""
        if self.clock is None:
            yield from self.source.scans(self.model)
            return
        for scan in self.source.scans(self.model, time_source="sensor"):
            scan.time[:] = self.clock.to_host(scan.time)
            scan.stamp = float(self.clock.to_host(scan.stamp))
            yield scan

    def rotations(self) -> Iterator[Rotation]:
        frames = CameraFrames(self.path, [c.name for c in self.rig.cameras if c.calibrated])
        window = self.rig.fusion.sync_window_s
        try:
            for scan in self.scans():
                yield self._rotation(scan, frames, window)
        finally:
            frames.close()

    def _rotation(self, scan: Scan, frames: CameraFrames, window: float) -> Rotation:
        times = {c.name: sweep_time(scan, c) for c in self.rig.cameras if c.calibrated}
        if times:
            frames.advance(max(times.values()) + window + READ_AHEAD_S)
            frames.drop_before(min(times.values()) - KEEP_BEHIND_S)
        rotation = Rotation(scan, {})
        for cam in self.rig.cameras:
            if cam.name not in times:
                rotation.missing[cam.name] = "no intrinsics or mounting in the rig"
                continue
            if cam.name not in frames.buffers:
                rotation.missing[cam.name] = "no image topic in the recording"
                continue
            t = times[cam.name]
            near = [r for r in frames.buffers[cam.name] if abs(r.stamp - t) <= window]
            candidates = []
            for r in near:
                if r.score is None:
                    r.score = blur_score(r.jpeg)
                    r.sharp = self.filters[cam.name].sharp(r.stamp, r.score)
                candidates.append(Candidate(cam.name, r.stamp, r.sharp, r))
            chosen = nearest_sharp(candidates, t, window)
            rotation.blurred += sum(not c.sharp for c in candidates)
            if chosen is None:
                rotation.missing[cam.name] = "blurred" if candidates else f"no frame within {window * 1e3:.0f} ms"
                continue
            record: FrameRecord = chosen.key
            image = cv2.imdecode(np.frombuffer(record.jpeg, np.uint8), cv2.IMREAD_COLOR)
            rotation.frames[cam.name] = CameraFrame(cam.name, record.stamp, image, record.exposure_s, record.gain,
                                                    record.score)
        return rotation
