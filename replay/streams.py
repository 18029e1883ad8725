"""A recording as the stages consume it: rotations on the host clock and, per rotation, a frame per camera.

The LiDAR's own clock is mapped onto the host's once, from all of the recording's packets (`fusion.clock`),
so point times and camera stamps share one time line. Camera frames are read alongside in time order and
held only around the rotation being coloured. Only the frames within the sync window of a camera's sweep
are decoded, on a small thread pool (OpenCV decodes without holding Python's lock, so the decoding runs
beside the odometry), blur-scored and their brightness measured from that decode; while the rig stands
still (`still`, set from the odometry) nothing can be motion-blurred and the nearest frame is taken
unscored. Memory stays bounded however long the recording.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from calib.camera import brightness, grey_image
from calib.lidar_models import SensorModel
from calib.rig import LidarConfig, Rig, RigError, parse_rig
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

DECODE_THREADS = 2
DECODE_THREAD_PREFIX = "decode"  # the decoding threads' names
READ_AHEAD_S = 0.5  # frames are read this far past the rotation (their log time trails their capture)
KEEP_BEHIND_S = 1.0
SLOW_FPS = 20.0  # below this frame rate a camera's sync window is half its frame interval
MAX_WINDOW_S = 0.25  # the widest sync window a slow camera gets
# the shares of a frame's size its JPEG decodes at directly (libjpeg scales in its inverse DCT)
FRAME_DECODES = {1.0: cv2.IMREAD_COLOR, 0.5: cv2.IMREAD_REDUCED_COLOR_2}
# the resolutions a replay reads frames at (`litmap replay --resolution`), and its default: half the size
# each way, a quarter of the pixels to decode, enhance and smooth (README, *Replay and mapping*, "Frames at
# half size")
RESOLUTIONS = {"full": 1.0, "half": 0.5}
REPLAY_RESOLUTION = "half"


def recording_rig(source: LidarSource) -> Rig | None:
    """The rig file a recording carries in its metadata (None when it carries none: a capture or a bag)."""
    return metadata_rig(source.metadata, source.path)


def metadata_rig(metadata: dict[str, dict[str, str]], path: Path) -> Rig | None:
    """The rig in a recording's metadata (None when there is none); one that cannot be right is one line."""
    text = metadata.get(METADATA_NAME, {}).get(META_RIG)
    if not text:
        return None
    try:
        return parse_rig(text, f"{path} (its rig)")
    except RigError as err:
        raise SourceError(f"{err}; pass --rig rig.yaml") from None


def fit_recording_clock(sources: LidarSource | Sequence[LidarSource],
                        model: SensorModel) -> tuple[SensorClock | None, tuple[float, float] | None]:
    """The sensor→host clock of a recording's data packets over all its files (None without enough), and
    the host-time span the packets cover (None without packets)."""
    sensor, host = [], []
    for raw, stamps in _chained([sources] if isinstance(sources, LidarSource) else sources):
        sensor.append(sensor_time_s(PacketFields(raw).timestamp, stamps))
        host.append(stamps)
    span = (float(min(h.min() for h in host)), float(max(h.max() for h in host))) if host else None
    if not sensor or sum(len(s) for s in sensor) < 2:
        return None, span
    duration = float(model.firing_offsets_s(False)[-1, -1])
    return fit_clock(np.concatenate(sensor), np.concatenate(host), packet_duration_s=duration), span


def _camera_window(buffer: deque[FrameRecord], window: float) -> float:
    """The sync window for one camera: the rig's (made for 30 fps: half its frame interval), or, for a camera
    running below `SLOW_FPS`, half its frame interval (a webcam in the dark at 7.5 fps has a frame every
    133 ms: a 16 ms window finds one for a rotation in four; the motion-aware projection makes up for the
    time between sweep and frame), at most `MAX_WINDOW_S`."""
    if len(buffer) < 3:
        return window
    stamps = np.fromiter((r.stamp for r in buffer), np.float64, len(buffer))
    steps = np.diff(np.sort(stamps))
    steps = steps[steps > 1e-4]  # a repeated frame
    interval = float(np.median(steps)) if len(steps) else 0.0
    if interval <= 1.0 / SLOW_FPS:
        return window
    return float(min(max(window, 0.5 * interval + 1e-3), max(window, MAX_WINDOW_S)))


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
    judged: bool = False
    decoded: Future | None = None  # its `Decoded`, while rotations that may take it are being chosen
    users: int = 0  # how many of those


@dataclass
class Decoded:
    """A frame's JPEG decoded in the pool, with what is measured there, off the stages' thread."""

    image: np.ndarray | None  # BGR, None when the JPEG does not decode
    scale: float = 1.0  # the image's size as a share of the frame's (`FRAME_DECODES`)
    score: float | None = None  # blur score, None when not asked for
    brightness: float | None = None
    grey: tuple[float, np.ndarray] | None = None  # (scale, the image in grey at it) for the odometry


def _camera_frame(name: str, record: FrameRecord, decoded: Decoded) -> CameraFrame:
    frame = CameraFrame(name, record.stamp, decoded.image, record.exposure_s, record.gain, record.score,
                        decoded.scale)
    if decoded.brightness is not None:
        frame.brightness = decoded.brightness  # (found where it decoded, off the stages' thread)
    if decoded.grey is not None:
        frame.keep_grey(*decoded.grey)
    return frame


def _candidates(near: list[FrameRecord], t: float, still: bool) -> list[FrameRecord]:
    """The frames within a camera's sync window that compete for its sweep at `t`: all of them, or while the
    rig stands still (nothing can be motion-blurred) the nearest, and the next nearest should the nearest not
    decode or have been judged blurred while the rig moved (`_choose` decodes it only then)."""
    return sorted(near, key=lambda r: abs(r.stamp - t))[:2] if still else near


def _start_decoding(pending: list[tuple[str, float, list[FrameRecord], float]], still: bool,
                    pool: ThreadPoolExecutor | None, scale: float, grey_scale: float | None) -> None:
    """Each camera's candidate frames not yet decoding sent to the pool (while the rig stands still, the
    nearest alone), decoded at `scale` of their size, scored unless the rig stands still, and made grey at
    `grey_scale` of it for the odometry (None: not)."""
    for _name, t, near, _window in pending:
        for r in _candidates(near, t, still)[:1 if still else None]:
            _submit(r, pool, not still, scale, grey_scale)


def _submit(record: FrameRecord, pool: ThreadPoolExecutor | None, score: bool, scale: float,
            grey_scale: float | None) -> Future:
    """The frame's decoding, sent to the pool unless it is there already."""
    if record.decoded is None:
        record.decoded = pool.submit(_decode, record.jpeg, score, scale, grey_scale)
    return record.decoded


def _decode(jpeg: bytes, score: bool, scale: float = 1.0, grey_scale: float | None = None) -> Decoded:
    """The JPEG decoded at `scale` of its size (by JPEG's own DCT scaling: a quarter of the pixels to make
    for half, and no resizing after), its blur score when asked, brightness and grey image."""
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), FRAME_DECODES[scale])
    if image is None:
        return Decoded(None)
    plain = grey_image(image) if score or grey_scale is not None else None  # (in grey once, for both)
    grey = None if grey_scale is None else (grey_scale, grey_image(plain, grey_scale / scale))
    return Decoded(image, scale, blur_score(plain, scale) if score else None, brightness(image), grey)


@dataclass
class Rotation:
    """One rotation and the frame chosen for each camera; `missing` says why a camera has none."""

    scan: Scan
    frames: dict[str, CameraFrame]
    missing: dict[str, str] = field(default_factory=dict)
    blurred: int = 0  # candidate frames skipped as blurred
    jpegs: dict[str, bytes] = field(default_factory=dict)  # the chosen frames as recorded
    nearest: dict[str, CameraFrame] = field(default_factory=dict)  # per camera without a chosen frame, the
    # nearest decodable one, blurred: the odometry tracks corners through motion blur that colouring must not take
    resolver: Callable[[], None] | None = field(default=None, repr=False)

    @property
    def motion_frames(self) -> dict[str, CameraFrame]:
        """The frames the odometry tracks: the chosen (sharp) one per camera, else the nearest decodable."""
        return {**self.nearest, **self.frames}

    def resolve(self) -> Rotation:
        """Wait for the candidate frames' decoding and choose each camera's frame (once)."""
        if self.resolver is not None:
            resolver, self.resolver = self.resolver, None
            resolver()
        return self


def _chained(sources: Sequence[LidarSource]) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    for source in sources:
        yield from source.batches()


class CameraFrames:
    """Frames of the rig's cameras in capture order, over all files of a recording, read ahead of the
    rotation being coloured."""

    def __init__(self, readers: Sequence[RecordingReader], cameras: list[str],
                 latency_s: Mapping[str, float] | None = None) -> None:
        """`readers`: one per file of the recording, in order; closed by `close()`."""
        self.readers = list(readers)
        self.latency_s = dict(latency_s or {})  # per camera: a frame's stamp less this is its capture time
        self.max_latency_s = max(self.latency_s.values(), default=0.0)
        have = set().union(*(r.cameras() for r in self.readers)) if self.readers else set()
        self.cameras = [c for c in cameras if c in have]
        topics = [camera_image_topic(c) for c in self.cameras] + [camera_exposure_topic(c) for c in self.cameras]
        self._messages = (item for r in self.readers for item in r.decoded(topics)) if self.cameras else iter(())
        self.buffers: dict[str, deque[FrameRecord]] = {c: deque() for c in self.cameras}
        self._exposures: dict[tuple[str, int], tuple[float, float]] = {}
        self._pending: dict[str, list[tuple[int, FrameRecord]]] = {c: [] for c in self.cameras}
        self.read_until = -np.inf
        self.done = not self.cameras

    def close(self) -> None:
        for reader in self.readers:
            reader.close()

    @property
    def problems(self) -> list[str]:
        return [line for r in self.readers for line in r.problems]

    @property
    def skipped(self) -> int:
        return sum(r.undecodable for r in self.readers)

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
                record = FrameRecord(camera, stamp_ns * 1e-9 - self.latency_s.get(camera, 0.0), bytes(m.data))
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
    """Rotations of a recording (one file, or the numbered files of a split recording, read as one) with,
    for each, the sharp frame of every camera nearest its sweep time. `start_s`/`end_s` keep the part of
    the recording between those seconds after its first rotation."""

    def __init__(self, paths: str | Path | Sequence[str | Path], rig: Rig | None = None, model: str | None = None,
                 start_s: float | None = None, end_s: float | None = None, frame_scale: float = 1.0) -> None:
        """`frame_scale`: the share of their size camera frames are decoded at (`FRAME_DECODES`; the replay's
        is `RESOLUTIONS[REPLAY_RESOLUTION]`)."""
        if frame_scale not in FRAME_DECODES:
            raise ValueError(f"frames decode at {', '.join(f'{s:g}' for s in FRAME_DECODES)} of their size, "
                             f"not {frame_scale:g}")
        self.frame_scale = frame_scale
        self.paths = [Path(p) for p in ([paths] if isinstance(paths, (str, Path)) else paths)]
        if not self.paths:
            raise SourceError("no recording given")
        self.sources = [open_lidar(p) for p in self.paths]
        self.source = self.sources[0]
        self.path = self.paths[0]
        self.model, self.model_source = self.source.resolve_model(model)
        self.problems: list[str] = []
        self.rig = rig if rig is not None else recording_rig(self.source)
        if self.rig is None:
            self.rig = Rig(LidarConfig(model=self.model.name), ())
            self._problem(f"{self.path}: carries no rig file, so no camera is used (pass --rig rig.yaml for "
                          "colours)")
        self.clock, self.span = fit_recording_clock(self.sources, self.model)
        self.filters = {c.name: BlurFilter(self.rig.fusion.blur_threshold) for c in self.rig.cameras}
        self.start_s, self.end_s = start_s, end_s
        self.still = False  # set by the pipeline from the odometry: nothing moves enough to blur a frame
        self.grey_scale: float | None = None  # set by the pipeline: the odometry tracks frames in grey at this scale
        self.skipped_frames = 0  # camera messages or images that could not be decoded

    @property
    def duration_s(self) -> float:
        """Seconds of LiDAR data that `scans()` will cover (start/end applied)."""
        if self.span is None:
            return 0.0
        end = self.span[1] - self.span[0] if self.end_s is None else min(self.end_s, self.span[1] - self.span[0])
        return max(end - (self.start_s or 0.0), 0.0)

    def scans(self) -> Iterator[Scan]:
        """Rotations with point times and stamps on the host clock."""
        from recorder.velodyne import ScanAssembler

        time_source = "host" if self.clock is None else "sensor"
        assembler = ScanAssembler(self.model, None, time_source=time_source)
        first = None

        def mapped(scans: Iterator[Scan]) -> Iterator[Scan]:
            for scan in scans:
                if self.clock is not None:
                    scan.time[:] = self.clock.to_host(scan.time)
                    scan.stamp = float(self.clock.to_host(scan.stamp))
                yield scan

        def all_scans() -> Iterator[Scan]:
            for raw, stamps in _chained(self.sources):
                yield from assembler.scans(raw, stamps)
            yield from assembler.finish()

        for scan in mapped(all_scans()):
            first = scan.stamp if first is None else first
            if self.start_s is not None and scan.stamp - first < self.start_s:
                continue
            if self.end_s is not None and scan.stamp - first > self.end_s:
                break
            yield scan
        message = assembler.problems.message(", ".join(str(p) for p in self.paths))
        for line in ([message] if message else []) + [p for src in self.sources for p in src.problems]:
            self._problem(line)

    def rotations(self, resolved: bool = True) -> Iterator[Rotation]:
        """Every rotation with its frames; `resolved=False` yields each as soon as its frames are being
        decoded (call `Rotation.resolve()` before using them) so that other work can run meanwhile. Each is
        read, and its frames start decoding, before the one before it is given."""
        mcaps: list[RecordingReader] = []
        try:  # (a file replaced since it was opened may fail here: the readers made so far are closed)
            for src in (src for src in self.sources if src.kind == "mcap"):
                mcaps.append(src.reader())
            frames = CameraFrames(mcaps, [c.name for c in self.rig.cameras if c.calibrated], self.rig.latencies)
        except BaseException:
            for reader in mcaps:
                reader.close()
            raise
        window = self.rig.fusion.sync_window_s
        pool = ThreadPoolExecutor(DECODE_THREADS, thread_name_prefix=DECODE_THREAD_PREFIX) if frames.cameras else None
        ahead: Rotation | None = None  # read, its frames decoding while the one before is used
        scans = self.scans()
        try:
            while True:
                try:
                    scan = next(scans, None)
                except Exception:
                    if ahead is not None:  # what was read before the failure is given first
                        yield ahead.resolve() if resolved else ahead
                    raise
                if scan is None:
                    break
                rotation = self._rotation(scan, frames, window, pool)
                if ahead is not None:
                    yield ahead.resolve() if resolved else ahead
                ahead = rotation
            if ahead is not None:
                yield ahead.resolve() if resolved else ahead
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
            frames.close()
            for line in frames.problems:
                self._problem(line)
            self.skipped_frames += frames.skipped

    @property
    def skipped_messages(self) -> int:
        """Damaged messages skipped so far (LiDAR and camera), each counted once."""
        return sum(src.skipped for src in self.sources) + self.skipped_frames

    def _rotation(self, scan: Scan, frames: CameraFrames, window: float, pool: ThreadPoolExecutor | None) -> Rotation:
        """A rotation whose candidate frames start decoding now, a rotation ahead of their use: scored if the
        rig moved at the last word (`still`), which `_choose` then takes as it stands."""
        times = {c.name: sweep_time(scan, c) for c in self.rig.cameras if c.calibrated}
        still = self.still
        if times:
            frames.advance(max(times.values()) + max(window, MAX_WINDOW_S) + READ_AHEAD_S
                           + frames.max_latency_s)  # (a frame is logged that late)
            frames.drop_before(min(times.values()) - KEEP_BEHIND_S)
        rotation = Rotation(scan, {})
        pending: list[tuple[str, float, list[FrameRecord], float]] = []
        for cam in self.rig.cameras:
            if cam.name not in times:
                rotation.missing[cam.name] = "no intrinsics or mounting in the rig"
                continue
            if cam.name not in frames.buffers:
                rotation.missing[cam.name] = "no image topic in the recording"
                continue
            t = times[cam.name]
            buffer = frames.buffers[cam.name]
            reach = _camera_window(buffer, window)
            near = sorted((r for r in buffer if abs(r.stamp - t) <= reach), key=lambda r: r.stamp)
            for r in near:
                r.users += 1
            pending.append((cam.name, t, near, reach))
        _start_decoding(pending, still, pool, self.frame_scale, self.grey_scale)
        rotation.resolver = lambda: self._choose(rotation, pending, pool)
        return rotation

    def _choose(self, rotation: Rotation, pending: list[tuple[str, float, list[FrameRecord], float]],
                pool: ThreadPoolExecutor) -> None:
        still = self.still
        _start_decoding(pending, still, pool, self.frame_scale, self.grey_scale)  # those not decoded ahead (the
        # rig stood still then)
        for name, t, near, window in pending:
            candidates, decodes = [], {}
            for r in _candidates(near, t, still):
                decoded = _submit(r, pool, not still, self.frame_scale, self.grey_scale).result()
                image = decoded.image
                if not r.judged:
                    r.judged = True
                    if image is None:
                        r.sharp = False
                        self.skipped_frames += 1
                        self._problem(f"{name}: an undecodable camera frame at {r.stamp:.3f} s was skipped")
                    elif still:
                        r.sharp = True  # nothing can be motion-blurred: taken as sharp
                    else:
                        r.score = blur_score(image, decoded.scale) if decoded.score is None else decoded.score
                        r.sharp = self.filters[name].sharp(r.stamp, r.score)
                decodes[id(r)] = decoded
                candidates.append(Candidate(name, r.stamp, r.sharp, r))
                if still and r.sharp:
                    break  # standing still, the nearest sharp frame is the one: the next is not decoded
            for r in near:
                r.users -= 1
                if not r.users:
                    r.decoded = None  # the image lives on in the rotation only (a candidate again is decoded again)
            chosen = nearest_sharp(candidates, t, window)
            decodable = [c for c in candidates if decodes[id(c.key)].image is not None]
            rotation.blurred += sum(not c.sharp for c in decodable)
            if chosen is None:
                rotation.missing[name] = ("blurred" if decodable else "undecodable frame") if candidates \
                    else f"no frame within {window * 1e3:.0f} ms"
                if decodable:
                    nearest: FrameRecord = min(decodable, key=lambda c: abs(c.stamp - t)).key
                    rotation.nearest[name] = _camera_frame(name, nearest, decodes[id(nearest)])
                continue
            record: FrameRecord = chosen.key
            rotation.frames[name] = _camera_frame(name, record, decodes[id(record)])
            rotation.jpegs[name] = record.jpeg

    def _problem(self, line: str) -> None:
        if line not in self.problems:
            self.problems.append(line)
