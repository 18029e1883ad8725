"""`litmap colourise`: one scan coloured by one or more photos, through the same fusion code as a replay.

For users with a scan and photos but no recording, and to check a calibration on real data: the overlay
PNGs show every visible point drawn over its photo, coloured by range, so a misaligned `T_cam_lidar` shows
as edges that do not meet.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from calib.figures import depth_overlay
from calib.rig import Rig
from calib.types import CameraFrame, ColouredScan
from fusion.colourise import ColourStats, camera_view, colourise, options_for_scan

from .pointclouds import read_scan

OUTPUT_SUFFIXES = (".ply", ".npz")


@dataclass
class ColouriseReport:
    scan: ColouredScan
    stats: ColourStats
    in_view: dict[str, int] = field(default_factory=dict)  # points inside each camera's image
    overlays: list[Path] = field(default_factory=list)


def load_image(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError(f"{path}: not an image OpenCV can read")
    if image.dtype != np.uint8:
        image = cv2.convertScaleAbs(image, alpha=255.0 / max(float(image.max()), 1.0))
    if image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image


def colourise_files(scan_path: Path, images: dict[str, Path], rig: Rig, out: Path) -> ColouriseReport:
    """Colour the scan in `scan_path` with `images` (camera name → photo) and write `out` (.ply or .npz)
    plus an overlay PNG per camera beside it."""
    if out.suffix.lower() not in OUTPUT_SUFFIXES:
        raise ValueError(f"{out}: write .ply or .npz")
    names = [c.name for c in rig.cameras]
    for name in images:
        if name not in names:
            raise ValueError(f"the rig has no camera {name!r}; it has {', '.join(names) or 'none'}")
        cam = rig.camera(name)
        if not cam.calibrated:
            raise ValueError(f"rig camera {name} has no K, D and T_cam_lidar: it cannot colour anything")
    scan = read_scan(scan_path)
    frames = {}
    for name, path in images.items():
        image = load_image(path)
        cam = rig.camera(name)
        if (image.shape[1], image.shape[0]) != (cam.width, cam.height):
            raise ValueError(f"{path}: image is {image.shape[1]}×{image.shape[0]}, the rig's {name} is "
                             f"{cam.width}×{cam.height}")
        frames[name] = CameraFrame(name, 0.0, image)
    options = options_for_scan(scan)
    cameras = tuple(rig.camera(n) for n in images)
    coloured, stats = colourise(scan, cameras, frames, options=options, blur_threshold=0.0)
    report = ColouriseReport(coloured, stats)
    (write_coloured_ply if out.suffix.lower() == ".ply" else write_coloured_npz)(coloured, out)
    for cam in cameras:
        view = camera_view(scan, cam, options)
        report.in_view[cam.name] = int(view.in_view.sum())
        png = overlay_path(out, cam.name)
        cv2.imwrite(str(png), overlay(frames[cam.name].image, view.u, view.v, view.rng, view.visible))
        report.overlays.append(png)
    return report


def overlay_path(out: Path, camera: str) -> Path:
    """Where `colourise_files` draws a camera's overlay: beside the coloured scan, OUT.CAMERA.png."""
    return out.with_name(f"{out.stem}.{camera}.png")


def overlay(image: np.ndarray, u: np.ndarray, v: np.ndarray, rng: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """The photo with each visible point as a dot coloured by range (turbo colour map, near = blue)."""
    return depth_overlay(image, np.column_stack([u, v]), rng, visible)


def write_coloured_ply(scan: ColouredScan, path: Path) -> None:
    """Binary PLY with x y z, red green blue, the camera that coloured each point (−1 none) and flags."""
    s = scan.scan
    rec = np.empty(len(s), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"),
                                  ("blue", "u1"), ("camera", "i1"), ("coloured", "u1"), ("occluded", "u1"),
                                  ("intensity", "u1")])
    rec["x"], rec["y"], rec["z"] = s.xyz[:, 0], s.xyz[:, 1], s.xyz[:, 2]
    rec["red"], rec["green"], rec["blue"] = scan.rgb[:, 0], scan.rgb[:, 1], scan.rgb[:, 2]
    rec["camera"], rec["coloured"], rec["occluded"] = scan.camera, scan.coloured, scan.occluded
    rec["intensity"] = s.intensity
    props = [("x", "float"), ("y", "float"), ("z", "float"), ("red", "uchar"), ("green", "uchar"),
             ("blue", "uchar"), ("camera", "char"), ("coloured", "uchar"), ("occluded", "uchar"),
             ("intensity", "uchar")]
    header = ["ply", "format binary_little_endian 1.0",
              f"comment litmap colourise; camera index into: {' '.join(scan.cameras)}",
              f"element vertex {len(s)}", *[f"property {t} {n}" for n, t in props], "end_header"]
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(rec.tobytes())


def write_coloured_npz(scan: ColouredScan, path: Path) -> None:
    s = scan.scan
    np.savez(path, xyz=s.xyz, rgb=scan.rgb, coloured=scan.coloured, camera=scan.camera, occluded=scan.occluded,
             cameras=np.array(scan.cameras), intensity=s.intensity, ring=s.ring, time=s.time)
