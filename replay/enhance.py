"""`litmap enhance`: low-light enhancement for users who want the enhanced frames themselves.

An image gives an image; a folder of images gives a folder of the same names; a recording gives, per
camera, an MP4 of its enhanced frames in capture order (with the temporal smoothing the replay uses), or
the frames as JPEGs with `frames=True`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from itertools import islice
from pathlib import Path
from typing import TypeVar

import cv2
import numpy as np

from fusion.enhance import Enhancer, TemporalSmoother
from fusion.enhance.runtime import wants_enhancing
from recorder.recording import RecordingReader

T = TypeVar("T")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")


@dataclass
class EnhanceReport:
    written: list[Path] = field(default_factory=list)
    frames: int = 0
    enhanced: int = 0
    skipped: list[str] = field(default_factory=list)  # unreadable inputs, one line each


def enhance_images(inputs: list[Path], out: Path, mode: str, threshold: float, enhancer: Enhancer,
                   progress: Callable[[int], None] | None = None) -> EnhanceReport:
    """Each image enhanced (or copied as it is when bright, in auto mode) into `out` (a file for one input
    file, else a folder)."""
    report = EnhanceReport()
    single = len(inputs) == 1 and out.suffix.lower() in IMAGE_SUFFIXES
    if not single:
        out.mkdir(parents=True, exist_ok=True)
    for batch in _batched(inputs, max(enhancer.threads, 1)):
        read = []
        for path in batch:
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if image is None:
                report.skipped.append(f"{path}: not a readable image, skipped")
                continue
            read.append((path, image))
        enhanced = _enhanced_side_by_side(enhancer, [im for _, im in read], mode, threshold)
        for (path, image), better in zip(read, enhanced):
            report.frames += 1
            if better is not None:
                image = better
                report.enhanced += 1
            target = out if single else out / path.name
            if not cv2.imwrite(str(target), image):
                raise OSError(f"{target}: could not write the image")
            report.written.append(target)
            if progress:
                progress(1)
    return report


def enhance_recording(recording: Path, out: Path, mode: str, threshold: float, enhancer: Enhancer,
                      frames: bool = False, progress: Callable[[int], None] | None = None) -> EnhanceReport:
    """Every camera's frames of a recording, enhanced and smoothed, as `out/CAMERA.mp4` (or JPEGs)."""
    report = EnhanceReport()
    out.mkdir(parents=True, exist_ok=True)
    writers: dict[str, cv2.VideoWriter] = {}
    smoothers: dict[str, TemporalSmoother] = {}
    rates: dict[str, float] = {}
    with RecordingReader(recording) as reader:
        cameras = reader.cameras()
        if not cameras:
            raise ValueError(f"{recording}: holds no camera frames to enhance")
        rates = _frame_rates(reader, cameras)
        for batch in _batched(reader.images(), max(enhancer.threads, 1)):
            decoded = []
            for msg in batch:
                image = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
                if image is None:
                    report.skipped.append(f"{recording}: an undecodable {msg.camera} frame at "
                                          f"{msg.stamp_ns * 1e-9:.3f} s")
                    continue
                decoded.append((msg, image))
            enhanced = _enhanced_side_by_side(enhancer, [im for _, im in decoded], mode, threshold)
            for (msg, image), better in zip(decoded, enhanced):
                report.frames += 1
                smoother = smoothers.setdefault(msg.camera, TemporalSmoother())
                if better is not None:
                    image = smoother(image, better) if not frames else better
                    report.enhanced += 1
                else:
                    smoother.reset()
                if frames:
                    target = out / msg.camera / f"{msg.stamp_ns}.jpg"
                    target.parent.mkdir(exist_ok=True)
                    cv2.imwrite(str(target), image, [cv2.IMWRITE_JPEG_QUALITY, 92])
                    report.written.append(target)
                else:
                    writer = writers.get(msg.camera)
                    if writer is None:
                        target = out / f"{msg.camera}.mp4"
                        h, w = image.shape[:2]
                        writer = cv2.VideoWriter(str(target), cv2.VideoWriter_fourcc(*"mp4v"), rates[msg.camera],
                                                 (w, h))
                        if not writer.isOpened():
                            raise OSError(f"{target}: OpenCV cannot write MP4 video here; use --frames")
                        writers[msg.camera] = writer
                        report.written.append(target)
                    writer.write(image)
                if progress:
                    progress(1)
        for line in reader.problems:
            report.skipped.append(line)
    for writer in writers.values():
        writer.release()
    return report


def _batched(items: Iterable[T], n: int) -> Iterator[list[T]]:
    """`itertools.batched` (Python 3.12) as lists, for 3.10 and 3.11."""
    it = iter(items)
    while batch := list(islice(it, n)):
        yield batch


def _enhanced_side_by_side(enhancer: Enhancer, images: list[np.ndarray], mode: str,
                           threshold: float) -> list[np.ndarray | None]:
    """Each image's enhanced version (None where it is not wanted), the wanted ones run side by side on all
    cores (a frame alone runs on one), so consecutive frames of a camera stream share the machine."""
    wanted = [k for k, image in enumerate(images) if wants_enhancing(image, mode, threshold)]
    out: list[np.ndarray | None] = [None] * len(images)
    for k, image in zip(wanted, enhancer([images[k] for k in wanted])):
        out[k] = image
    return out


def _frame_rates(reader: RecordingReader, cameras: list[str]) -> dict[str, float]:
    """Each camera's frame rate from its stamps (the video's rate), 30 fps when it cannot tell."""
    stamps: dict[str, list[int]] = {c: [] for c in cameras}
    for info in reader.images():
        stamps[info.camera].append(info.stamp_ns)
        if all(len(v) >= 100 for v in stamps.values()):
            break
    rates = {}
    for camera, s in stamps.items():
        d = np.diff(np.sort(np.array(s, np.float64))) * 1e-9
        rates[camera] = float(np.clip(1.0 / np.median(d), 1.0, 240.0)) if len(d) else 30.0
    return rates

