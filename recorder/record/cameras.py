"""Camera capture: one thread per camera, JPEG bytes as the camera delivers them.

A camera that delivers MJPEG is stored byte for byte (no decode and re-encode: no quality lost, little
CPU); anything else is encoded once. A camera that fails is reported and reopened with backoff while the
other streams keep recording, because an unplugged USB cable in a mine must not cost the LiDAR data.

``testpattern:`` sources are a light moving test pattern (numpy + OpenCV only) with the frame counter and
time burned in, at the rig's size and fps. ``testpattern:NAME?fail_after=N&down=S`` fails after N frames
and stays failed for S seconds (default: for ever), to exercise the failure path like an unplugged camera.
``sim:`` sources are cameras of the simulated rig, which only `litmap sim` renders (the recorder never
imports the simulator's 3-D stack): the recorder refuses them before it starts.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol
from urllib.parse import parse_qs

import cv2
import numpy as np

from calib.rig import SIM_SCHEME, TEST_PATTERN_SCHEME, CameraConfig, Rig, RigError

JPEG_QUALITY = 90
BACKOFF_S = (0.5, 1.0, 2.0, 5.0, 10.0)
PATTERN_MAX_LAG_S = 1.0


class CameraFailure(Exception):
    """A camera stopped delivering frames; the message says why, in one line."""


class SourceEnded(CameraFailure):
    """A finite source (a video file) has no more frames; it is not reopened (that would repeat data)."""


@dataclass
class CameraCounters:
    """What the status line and /diagnostics show for one camera."""

    frames: int = 0
    bytes: int = 0
    queue_drops: int = 0
    failures: int = 0
    state: str = "starting"  # starting, recording, failed, ended
    message: str = ""
    passthrough: bool = False  # True when the camera's own MJPEG bytes are stored
    events: list[str] = field(default_factory=list)


class FrameSource(Protocol):
    def read(self) -> tuple[bytes, int]:
        """Next JPEG and its capture time (ns); raises CameraFailure."""

    def exposure(self) -> tuple[float, float] | None:
        """(exposure time s, gain as a multiple of unity, 0 when unknown) the device reported for the frame
        just read; None when it reports no exposure."""

    def close(self) -> None: ...


V4L2_EXPOSURE_UNIT_S = 100e-6  # V4L2's exposure_time_absolute counts 100 µs steps
MAX_BUFFER_AGE_MS = 1000.0  # a V4L2 buffer stamp older than this is on another clock: the arrival time is used
V4L2_EXPOSURE_MANUAL = 1  # V4L2's exposure_auto menu: 0 auto, 1 manual, 2 shutter priority, 3 aperture priority


def _encode(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise CameraFailure("JPEG encoding failed")
    return buf.tobytes()


_PATTERN_DELIVERED: dict[str, int] = {}  # frames each test pattern delivered in this process, across reopenings
_PATTERN_FAILED_AT: dict[str, float] = {}  # when a test pattern with fail_after went down (monotonic s)


class PatternCamera:
    """A moving test pattern on a fixed frame clock, stamped with its frame time like a camera with
    hardware timestamps; each frame is JPEG-encoded once, as a camera's MJPEG would be."""

    def __init__(self, cfg: CameraConfig, options: dict[str, str]) -> None:
        self.cfg = cfg
        self.fail_after = int(options["fail_after"]) if "fail_after" in options else None
        # a pattern may stand for a device that reports its exposure, so that the recorder's path for it runs
        self.reported = (float(options["exposure"]), float(options.get("gain", "1"))) if "exposure" in options \
            else None
        down_s = float(options.get("down", "inf"))
        failed_at = _PATTERN_FAILED_AT.get(cfg.name)
        if failed_at is not None:
            if time.monotonic() - failed_at < down_s:
                raise CameraFailure(f"test pattern {cfg.name} is unplugged (simulated)")
            del _PATTERN_FAILED_AT[cfg.name]
            self.fail_after = None  # plugged back in: it stays up
        _PATTERN_DELIVERED.setdefault(cfg.name, 0)
        self.interval = 1.0 / cfg.fps
        h, w = cfg.height, cfg.width
        y, x = np.mgrid[0:h, 0:w]
        base = np.empty((h, w, 3), np.uint8)
        base[..., 0] = (x * 255 // max(w - 1, 1)).astype(np.uint8)
        base[..., 1] = (y * 255 // max(h - 1, 1)).astype(np.uint8)
        base[..., 2] = (((x // 40) + (y // 40)) % 2 * 160 + 40).astype(np.uint8)
        self.base = base
        self.count = 0
        self.mono0, self.wall0 = time.monotonic(), time.time_ns()
        self.next_t = self.mono0

    def read(self) -> tuple[bytes, int]:
        name = self.cfg.name
        if self.fail_after is not None and _PATTERN_DELIVERED[name] >= self.fail_after:
            _PATTERN_FAILED_AT[name] = time.monotonic()
            raise CameraFailure(f"test pattern {name} failed after {_PATTERN_DELIVERED[name]} frames "
                                "(simulated unplug)")
        now = time.monotonic()
        if now > self.next_t + PATTERN_MAX_LAG_S:  # stalled for long: skip frames, like a camera's driver would
            self.next_t += (now - self.next_t) // self.interval * self.interval
        elif self.next_t > now:  # a short stall is caught up, so every frame of the clock is delivered
            time.sleep(self.next_t - now)
        stamp = self.wall0 + int((self.next_t - self.mono0) * 1e9)
        self.next_t += self.interval
        frame = np.roll(self.base, (self.count * 8) % self.cfg.width, axis=1)
        text = f"{name} #{self.count} {stamp / 1e9:.3f}"
        scale = max(self.cfg.height / 480.0, 0.4)
        cv2.putText(frame, text, (20, int(60 * scale)), cv2.FONT_HERSHEY_SIMPLEX, 1.5 * scale, (255, 255, 255),
                    max(1, int(3 * scale)), cv2.LINE_AA)
        self.count += 1
        _PATTERN_DELIVERED[name] += 1
        return _encode(frame), stamp

    def exposure(self) -> tuple[float, float] | None:
        return self.reported

    def close(self) -> None:
        pass


class OpenCvSource:
    """A V4L2 device, a video file or a URL through OpenCV, asking for MJPEG at the rig's size and fps."""

    def __init__(self, cfg: CameraConfig) -> None:
        src = cfg.source
        self.is_file = Path(src).is_file() and not src.startswith("/dev/")
        self.is_device = src.isdigit() or src.startswith("/dev/video")
        if self.is_device:
            cap = cv2.VideoCapture(int(src) if src.isdigit() else src, cv2.CAP_V4L2)
        else:
            cap = cv2.VideoCapture(src)
        if not cap.isOpened():
            raise CameraFailure(f"cannot open camera source {src!r}")
        self.passthrough = False
        if self.is_device:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*"MJPG"))
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, cfg.width)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, cfg.height)
            cap.set(cv2.CAP_PROP_FPS, cfg.fps)
            fourcc = int(cap.get(cv2.CAP_PROP_FOURCC))
            if fourcc == cv2.VideoWriter_fourcc(*"MJPG"):
                # V4L2 hands over the camera's JPEG bytes untouched when conversion is off
                self.passthrough = bool(cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)) or bool(
                    cap.set(cv2.CAP_PROP_FORMAT, -1))
        self.cap, self.cfg = cap, cfg
        file_fps = cap.get(cv2.CAP_PROP_FPS) if self.is_file else 0.0
        self.interval = 1.0 / (file_fps if file_fps and file_fps > 0 else cfg.fps) if self.is_file else 0.0
        self.next_t = time.monotonic()
        self.count = 0

    def read(self) -> tuple[bytes, int]:
        if self.interval:  # a file plays at its own frame rate, like a camera would deliver it
            delay = self.next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            self.next_t = max(self.next_t + self.interval, time.monotonic() - self.interval)
        ok, frame = self.cap.read()
        stamp = self._device_stamp() if self.is_device else time.time_ns()
        if not ok or frame is None:
            if self.is_file:
                raise SourceEnded(f"video file {self.cfg.source} ended after {self.count} frames")
            raise CameraFailure(f"camera {self.cfg.source} delivered no frame (unplugged or stalled?)")
        self.count += 1
        if self.passthrough and frame.ndim <= 2 and frame.size > 2 and frame.flat[0] == 0xFF and frame.flat[1] == 0xD8:
            return frame.tobytes(), stamp
        self.passthrough = False
        return _encode(frame), stamp

    def _device_stamp(self) -> int:
        """The frame's time on the host clock (ns) from its V4L2 buffer timestamp (OpenCV's
        CAP_PROP_POS_MSEC: the kernel's CLOCK_MONOTONIC when the frame began to arrive, before the USB
        transfer, the JPEG's copy and this thread's wake-up), or the time it was handed over when the
        driver gives no such stamp (or one on another clock)."""
        now_ns, mono_ms = time.time_ns(), time.monotonic() * 1e3
        buffer_ms = float(self.cap.get(cv2.CAP_PROP_POS_MSEC))
        age_ms = mono_ms - buffer_ms
        if buffer_ms > 0 and 0.0 <= age_ms < MAX_BUFFER_AGE_MS:
            return now_ns - int(age_ms * 1e6)
        return now_ns

    def exposure(self) -> tuple[float, float] | None:
        """A V4L2 device's exposure_time_absolute (OpenCV's CAP_PROP_EXPOSURE, 100 µs steps) and gain (as a
        multiple of the rig's `gain_unity`; 0 without it), read after each frame while the device's
        exposure is manual; None for files, URLs, devices that give no exposure, and devices whose
        auto-exposure runs (UVC drivers report the last value set by hand then, not the one used: fusion
        balances such cameras from the points they share instead)."""
        if not self.is_device or int(self.cap.get(cv2.CAP_PROP_AUTO_EXPOSURE)) != V4L2_EXPOSURE_MANUAL:
            return None
        raw = float(self.cap.get(cv2.CAP_PROP_EXPOSURE))
        if not np.isfinite(raw) or raw <= 0:
            return None
        gain = float(self.cap.get(cv2.CAP_PROP_GAIN))
        unity = self.cfg.gain_unity
        return raw * V4L2_EXPOSURE_UNIT_S, gain / unity if unity and np.isfinite(gain) and gain > 0 else 0.0

    def close(self) -> None:
        self.cap.release()


def open_source(cfg: CameraConfig) -> FrameSource:
    """The source named by ``cfg.source``: ``testpattern:...``, a device index or path, a file or a URL."""
    if cfg.source.startswith(TEST_PATTERN_SCHEME):
        return PatternCamera(cfg, pattern_options(cfg.source))
    return OpenCvSource(cfg)


def pattern_options(source: str) -> dict[str, str]:
    """The options of ``testpattern:NAME?fail_after=N&down=S&exposure=S&gain=G`` (exposure and gain: what the
    pattern reports with each frame, as a device that gives them would)."""
    _name, _, query = source[len(TEST_PATTERN_SCHEME):].partition("?")
    options = {k: v[-1] for k, v in parse_qs(query).items()}
    unknown = set(options) - {"fail_after", "down", "exposure", "gain"}
    if unknown:
        raise CameraFailure(f"unknown test pattern option(s) {', '.join(sorted(unknown))} in {source!r}")
    try:
        int(options.get("fail_after", "0"))
        float(options.get("down", "0"))
        reported = [float(options.get(k, "1")) for k in ("exposure", "gain")]
    except ValueError:
        raise CameraFailure(f"test pattern options must be numbers in {source!r}") from None
    if not all(np.isfinite(x) and x > 0 for x in reported):
        raise CameraFailure(f"test pattern exposure and gain must be positive in {source!r}")
    if "gain" in options and "exposure" not in options:
        raise CameraFailure(f"test pattern gain needs an exposure too (…&exposure=S&gain=G) in {source!r}")
    return options


def check_sources(rig: Rig, rig_path: str) -> None:
    """Refuse, before recording starts, cameras the recorder cannot open at all (one line, naming the field)."""
    for i, cam in enumerate(rig.cameras):
        where = f"{rig_path}: cameras[{i}].source"
        if not cam.source:
            raise RigError(f"{where}: missing; the recorder needs a V4L2 device, a video file, a URL or "
                           f"{TEST_PATTERN_SCHEME}{cam.name}")
        if cam.source.startswith(SIM_SCHEME):
            raise RigError(f"{where}: {cam.source} is a camera of the simulated rig, which only `litmap sim` "
                           f"renders; use {TEST_PATTERN_SCHEME}{cam.name} for a test pattern")
        if cam.source.startswith(TEST_PATTERN_SCHEME):
            try:
                pattern_options(cam.source)
            except CameraFailure as err:
                raise RigError(f"{where}: {err}") from None


class CameraThread(threading.Thread):
    """Reads one camera for ever; failures are reported through ``report`` and retried with backoff."""

    def __init__(
        self,
        cfg: CameraConfig,
        sink: Callable[[str, bytes, int, tuple[float, float] | None], bool],
        report: Callable[[str, int, str], None],
        stop: threading.Event,
    ) -> None:
        super().__init__(name=f"camera-{cfg.name}", daemon=True)
        self.cfg, self.sink, self.report, self.stop_event = cfg, sink, report, stop
        self.counters = CameraCounters()

    def _fail(self, message: str, level: int) -> None:
        c = self.counters
        c.failures += 1
        c.message = message
        c.events.append(message)
        self.report(self.cfg.name, level, message)

    def run(self) -> None:
        c, attempt = self.counters, 0
        while not self.stop_event.is_set():
            try:
                source = open_source(self.cfg)
            except CameraFailure as err:
                self._fail(str(err), 2)
            except Exception as err:  # noqa: BLE001 - any camera fault is reported, never fatal
                self._fail(f"camera {self.cfg.name}: {type(err).__name__}: {err}", 2)
            else:
                if attempt:
                    self.report(self.cfg.name, 0, f"camera {self.cfg.name} is delivering frames again")
                c.state, c.message = "recording", ""
                c.passthrough = bool(getattr(source, "passthrough", False))
                try:
                    while not self.stop_event.is_set():
                        jpeg, stamp = source.read()
                        if self.sink(self.cfg.name, jpeg, stamp, source.exposure()):
                            c.frames += 1
                            c.bytes += len(jpeg)
                        else:
                            c.queue_drops += 1
                        attempt = 0
                except SourceEnded as err:
                    c.state = "ended"
                    self._fail(str(err), 1)
                    return
                except CameraFailure as err:
                    self._fail(str(err), 2)
                except Exception as err:  # noqa: BLE001
                    self._fail(f"camera {self.cfg.name}: {type(err).__name__}: {err}", 2)
                finally:
                    source.close()
            c.state = "failed"
            wait = BACKOFF_S[min(attempt, len(BACKOFF_S) - 1)]
            attempt += 1
            c.message = f"{c.message}; retrying in {wait:g} s"
            self.stop_event.wait(wait)
