"""`litmap review`: a raw recording as a Rerun `.rrd` — scans coloured by intensity and the camera
frames on one timeline — so a reviewer can look at what was captured before any processing."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from recorder.liveview.layout import SCAN, WORLD, camera_entity, intensity_colours
from recorder.recording import RecordingReader
from recorder.recording.output import OutputError, is_input

from .source import SourceError, open_lidar

__all__ = ["ReviewReport", "intensity_colours", "write_review"]


@dataclass
class ReviewReport:
    scans: int = 0
    points: int = 0
    images: dict[str, int] = field(default_factory=dict)
    model: str = ""
    problems: list[str] = field(default_factory=list)


def whole_image(data: bytes, media: str) -> bool:
    """Whether an encoded frame is whole by its markers: a JPEG starts with SOI and ends with EOI (a cut
    one lacks the end, a damaged one often the start; padding after EOI is allowed), a PNG starts with its
    signature and ends with IEND. No decoding: a review logs every frame."""
    if media == "image/png":
        return data[:8] == b"\x89PNG\r\n\x1a\n" and data[-8:-4] == b"IEND"
    return data[:2] == b"\xff\xd8" and data.rfind(b"\xff\xd9") > 2  # (padding or a trailer after EOI is fine)


def write_review(
    recording: str | Path, out: str | Path, *, model: str | None = None, every: int = 1,
    progress: Callable[[int], None] | None = None, salvage_suspect: bool = False,
) -> ReviewReport:
    """Log every `every`-th scan and every camera frame of `recording` into the Rerun file `out`."""
    import rerun as rr

    if is_input(Path(out), [Path(recording)]) is not None:
        raise OutputError(f"{out}: is the input {recording}; refusing to write over it")
    source = open_lidar(recording, salvage_suspect=salvage_suspect)
    sensor, _ = source.resolve_model(model)
    report = ReviewReport(model=sensor.name)
    stream = rr.RecordingStream("litmap", recording_id=Path(recording).stem)
    stream.save(str(out))
    stream.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for scan in source.scans(sensor):
        if scan.index % every:
            continue
        stream.set_time("time", timestamp=scan.stamp)
        stream.log(SCAN, rr.Points3D(scan.xyz, colors=intensity_colours(scan.intensity), radii=0.015))
        stream.log("plots/points_per_scan", rr.Scalars(float(len(scan))))
        report.scans += 1
        report.points += len(scan)
        if progress:
            progress(1)
    if source.kind == "mcap":
        with RecordingReader(source.path, salvage_suspect=salvage_suspect) as reader:
            damaged: dict[str, int] = {}
            for image in reader.images():
                media = "image/png" if "png" in image.format else "image/jpeg"
                data = bytes(image.data)
                if not whole_image(data, media):  # the viewer would show nothing or half a frame
                    damaged[image.camera] = damaged.get(image.camera, 0) + 1
                    continue
                stream.set_time("time", timestamp=image.stamp_ns * 1e-9)
                stream.log(camera_entity(image.camera), rr.EncodedImage(contents=data, media_type=media))
                report.images[image.camera] = report.images.get(image.camera, 0) + 1
            source.problems.extend(p for p in reader.problems if p not in source.problems)
            source.problems.extend(f"{recording}: {n} {camera} frame{'s' if n > 1 else ''} not a whole "
                                   f"image (cut or damaged): not logged"
                                   for camera, n in damaged.items())
    stream.flush()
    stream.disconnect()
    report.problems.extend(source.problems)
    if not report.scans and not report.images:
        found = f"; found {source.found}" if source.found else ""
        why = f" ({source.problems[0]})" if source.problems else ""
        raise SourceError(f"{recording}: nothing to review: no valid Velodyne data packets and no camera "
                          f"frames{found}{why}")
    return report
