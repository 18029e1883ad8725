"""`litmap calib …`: the calibration commands. Command-line glue only: the calibrations are `calib`'s (which
never opens a recording), the reading is `calib_recording`'s; each is imported when its command runs.

Every command that calibrates updates the rig file given with `--rig` in place, or writes a new one with
`-o`; prints a summary (`--json`: the same as JSON); and writes a report folder of PNGs and `report.json`
(`--report DIR`, default beside the rig written: `RIG-report/COMMAND[-CAMERA]/`).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import click
import numpy as np

from calib.rig import CameraConfig, Rig, RigError, dump_rig, load_rig

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")
RECORDING_SUFFIXES = (".mcap",)


class CalibCommandError(ValueError):
    """A command-line problem: one line naming it."""


def _progress(total: int | None, desc: str, unit: str):
    from .cli import _progress as bar

    return bar(total, desc, unit, leave=False)


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, (np.floating, float)):
        return None if not math.isfinite(float(value)) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


# -------------------------------------------------------------------------------------- rig and report


def _is_recording(path: Path) -> bool:
    return path.suffix.lower() in RECORDING_SUFFIXES


def _images_in(inputs: tuple[Path, ...]) -> list[Path]:
    files = []
    for p in inputs:
        if p.is_dir():
            files += sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
        elif p.suffix.lower() in IMAGE_SUFFIXES:
            files.append(p)
        else:
            raise CalibCommandError(f"{p}: not an image ({', '.join(IMAGE_SUFFIXES)}) or a recording (.mcap)")
    if not files:
        raise CalibCommandError(f"no images in {', '.join(map(str, inputs))}")
    return files


def _recording_rig(recording: Path) -> Rig | None:
    """The rig a recording carries in its metadata (None when it carries none). Read from the metadata
    alone: a camera-only capture (boards or a chart, the LiDAR unplugged) has no LiDAR to open."""
    from recorder.recording import RecordingReader

    from .streams import metadata_rig

    with RecordingReader(recording) as reader:
        return metadata_rig(reader.metadata(), recording)


def _rig_target(rig_path: Path | None, out: Path | None, inputs: list[Path], force: bool) -> Path:
    """Where the result goes: `-o` (a new file; an existing one only with --force, never an input), else the
    `--rig` file itself (updated in place)."""
    from recorder.recording.output import check_output

    if out is not None:
        check_output(out, inputs + ([rig_path] if rig_path is not None and rig_path != out else []), force=force)
        return out
    if rig_path is not None:
        return rig_path
    raise CalibCommandError("say where the result goes: --rig rig.yaml (updated in place) or -o NEW.yaml")


def _write_rig(rig: Rig, path: Path) -> None:
    """Written whole, then moved into place: a failed run leaves the old rig file as it was."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    try:
        partial.write_text(dump_rig(rig))
        load_rig(partial)  # what we write must load
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    os.replace(partial, path)


def _report_dir(report: Path | None, target: Path | None, name: str, inputs: list[Path]) -> Path:
    """The report folder: `--report`, else beside the rig written. An earlier report of litmap's there is
    replaced; a folder holding anything else is refused."""
    from recorder.recording.output import is_input

    folder = report if report is not None else (
        (target.with_name(target.stem + "-report") if target is not None else Path("calib-report")) / name)
    if is_input(folder, inputs):
        raise CalibCommandError(f"{folder}: the report folder would be inside an input; give --report DIR")
    if folder.exists():
        if not folder.is_dir():
            raise CalibCommandError(f"{folder}: exists and is not a folder; give --report DIR")
        others = [f for f in folder.iterdir() if f.suffix.lower() not in (".png", ".json", ".yaml")]
        if others:
            raise CalibCommandError(f"{folder}: holds files that are not a calibration report ({others[0].name}); "
                                    f"give --report DIR")
        for f in folder.iterdir():
            f.unlink()
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _finish(summary: dict, lines: list[str], report: Path, as_json: bool, started: float) -> None:
    summary = _plain(summary)
    summary["seconds_total"] = round(time.perf_counter() - started, 1)
    summary["report"] = str(report)
    (report / "report.json").write_text(json.dumps(summary, indent=2))
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    else:
        for line in lines:
            click.echo(line)
        pngs = sorted(p.name for p in report.glob("*.png"))
        click.echo(f"report: {report}/ ({len(pngs)} PNG{'' if len(pngs) == 1 else 's'}, report.json) in "
                   f"{summary['seconds_total']:.1f} s")


def _camera_from(rig: Rig | None, name: str, width: int, height: int, fps: float) -> tuple[Rig, CameraConfig]:
    """The rig camera `name`, or a new one of this image size (a rig of its own when there is none)."""
    from calib.rig import LidarConfig

    if rig is None:
        rig = Rig(LidarConfig(), ())
    for cam in rig.cameras:
        if cam.name == name:
            return rig, cam
    cam = CameraConfig(name, None, width, height, fps)
    return replace(rig, cameras=rig.cameras + (cam,)), cam


def _check_camera_name(name: str) -> None:
    """Refuse, before any work, a camera name a rig cannot hold."""
    from calib.rig import camera_name_problem

    bad = camera_name_problem(name)
    if bad:
        raise CalibCommandError(f"--camera {name!r}: {bad}")


def _rig_camera(rig: Rig, name: str) -> CameraConfig:
    """The rig's camera `name`; a name the rig lacks is a user error naming the cameras it has."""
    try:
        return rig.camera(name)
    except KeyError as err:
        raise CalibCommandError(str(err.args[0])) from None


def _replace_camera(rig: Rig, camera: CameraConfig) -> Rig:
    return replace(rig, cameras=tuple(camera if c.name == camera.name else c for c in rig.cameras))


def _load_start_rig(rig_path: Path | None, recording: Path | None) -> Rig | None:
    if rig_path is not None:
        if rig_path.exists():
            return load_rig(rig_path)
        if recording is None:
            return None
        raise CalibCommandError(f"{rig_path}: no such rig file")
    return _recording_rig(recording) if recording is not None else None


COMMON = [
    click.option("--rig", "rig_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
                 help="Rig file to start from and update in place (a recording's own rig when not given)."),
    click.option("-o", "--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
                 help="Write the updated rig here instead of updating --rig."),
    click.option("--report", type=click.Path(file_okay=False, path_type=Path), default=None,
                 help="Report folder (PNGs, report.json); default RIG-report/COMMAND beside the rig written."),
    click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON."),
    click.option("--force", is_flag=True, help="Replace an existing -o file."),
]


def _common(fn: Callable) -> Callable:
    for option in reversed(COMMON):
        fn = option(fn)
    return fn


@click.group("calib")
def calib() -> None:
    """Calibrate the rig: intrinsics, colour, extrinsic (targetless, all cameras), refine, latency, coverage,
    check."""


# ------------------------------------------------------------------------------------------- intrinsics


@calib.command("intrinsics")
@click.option("--camera", required=True, help="Rig camera the images are of.")
@click.argument("inputs", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option("--board", required=True, help="Board size in SQUARES, COLSxROWS: 10x7 for a 9×6-corner board.")
@click.option("--square", required=True, type=float, help="Side of one square in metres (e.g. 0.04).")
@click.option("--fisheye", is_flag=True, help="Equidistant fisheye model (k1..k4) instead of pinhole.")
@click.option("--fix-aspect", is_flag=True, help="Keep fx = fy (OpenCV's CALIB_FIX_ASPECT_RATIO).")
@click.option("--max-views", default=30, show_default=True, type=click.IntRange(5, 200),
              help="From a recording: at most this many diverse, sharp frames.")
@click.option("--camera-info", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write ROS camera_info YAML here (one is always written into the report).")
@click.option("--fps", default=30.0, show_default=True, type=click.FloatRange(0.1, 1000),
              help="Frame rate for a camera new to the rig (photos do not say).")
@_common
def intrinsics_cmd(camera: str, inputs: tuple[Path, ...], board: str, square: float, fisheye: bool, fix_aspect: bool,
                   max_views: int, camera_info: Path | None, fps: float, rig_path: Path | None, out: Path | None,
                   report: Path | None, as_json: bool, force: bool) -> None:
    """Camera intrinsics from checkerboard photos or a recording (IMAGES... | DIR | RECORDING.mcap): sub-pixel
    corners, outlier views left out with the reason, RMS and per-view errors, the principal point's
    uncertainty, PNGs of corner coverage and residuals, and ROS camera_info YAML."""
    from calib.board import parse_board
    from calib.camera_info import write_camera_info
    from calib.figures import intrinsics_coverage, intrinsics_residuals
    from calib.intrinsics import calibrate, choose_diverse, find_views, scan_frames

    started = time.perf_counter()
    b = parse_board(board, square)
    recording = inputs[0] if len(inputs) == 1 and _is_recording(inputs[0]) else None
    rig = _load_start_rig(rig_path, recording)
    _check_camera_name(camera)
    target = _rig_target(rig_path, out, list(inputs), force)
    if camera_info is not None:
        from recorder.recording.output import check_output

        check_output(camera_info, [*inputs, *([rig_path] if rig_path else []), target], force=force,
                     option="--camera-info")
    import cv2

    skipped: dict[str, int] = {}
    if recording is not None:
        from .calib_recording import camera_frames

        frames = ((f"{recording.name}@{stamp:.3f}", jpeg) for stamp, jpeg, _e in camera_frames(recording, camera))
        with _progress(None, f"boards in {camera}", "frame") as bar:
            def half(jpeg: bytes) -> np.ndarray:
                bar.update(1)
                return cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_REDUCED_GRAYSCALE_2)

            cands, seen = scan_frames(frames, b, half, lambda j: cv2.imdecode(np.frombuffer(j, np.uint8),
                                                                                cv2.IMREAD_GRAYSCALE))
        chosen, skipped = choose_diverse(cands, max_views)
        skipped = {"without a board": seen - len(cands), **skipped}
        if not chosen:
            raise CalibCommandError(f"{recording}: no {b.cols}×{b.rows}-square board in any of {seen} frames of "
                                    f"{camera}: check --board (squares, not corners) and that the whole board was in "
                                    f"view")
        images = [(c.name, c.load()) for c in chosen]
    else:
        images = [(p.name, cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)) for p in _images_in(inputs)]
        for name, img in images:
            if img is None:
                raise CalibCommandError(f"{name}: not an image OpenCV can read")
    sizes = {(img.shape[1], img.shape[0]) for _n, img in images}
    if len(sizes) > 1:
        raise CalibCommandError(f"the images differ in size ({', '.join(f'{w}×{h}' for w, h in sorted(sizes))}): "
                                f"give one camera's images")
    width, height = sizes.pop()
    with _progress(len(images), "corners", "image") as bar:
        def counted():
            for item in images:
                yield item
                bar.update(1)

        views, missing = find_views(counted(), b)
    result = calibrate(views, b, (width, height), camera, "fisheye" if fisheye else "pinhole", fix_aspect, missing)
    result.skipped = skipped
    rig, cam = _camera_from(rig, camera, width, height, fps)
    new = result.apply(cam)
    rig = _replace_camera(rig, new)
    folder = _report_dir(report, target, f"intrinsics-{camera}", list(inputs))
    intrinsics_coverage(result, folder / "corner_coverage.png")
    intrinsics_residuals(result, folder / "residuals.png")
    info = write_camera_info(folder / f"{camera}.camera_info.yaml", camera, width, height, new.K, new.D, new.model)
    if camera_info is not None:
        write_camera_info(camera_info, camera, width, height, new.K, new.D, new.model)
    _write_rig(rig, target)
    s = result.summary()
    sx, sy = result.principal_point_deg
    lines = [f"{camera}: RMS {result.rms_px:.3f} px over {len(result.used)} views "
             f"({len(result.views) - len(result.used)} left out); fx {s['fx']:.2f} fy {s['fy']:.2f} "
             f"cx {s['cx']:.2f}±{result.std['cx']:.2f} cy {s['cy']:.2f}±{result.std['cy']:.2f} px "
             f"(principal point ±{sx:.3f}° / ±{sy:.3f}° of camera angle); corners cover "
             f"{100 * result.coverage:.0f} % of the image",
             f"  {result.model} D = [{', '.join(f'{v:.5g}' for v in result.D)}]"]
    lines += [f"  left out: {v.name}: {v.reason}" for v in result.views if not v.used]
    if skipped:
        lines.append("  frames not used: " + ", ".join(f"{n} {k}" for k, n in skipped.items() if n))
    if result.coverage < 0.5:
        lines.append(f"  note: corners reached only {100 * result.coverage:.0f} % of the image; distortion near the "
                     f"edges is extrapolated: capture the board near the corners too")
    lines.append(f"rig: {target} ({camera} {'updated' if target == rig_path else 'written'}); camera_info: "
                 f"{camera_info or info}")
    _finish({"command": "intrinsics", **s, "rig": str(target)}, lines, folder, as_json, started)


# ----------------------------------------------------------------------------------------------- colour


def _chart_exposures(files: list[Path]) -> dict[str, float]:
    """Exposure time × gain per image from a `chart.yaml` beside them (the simulator writes one; a user can
    too: `views: [{image, exposure_s, gain}]`)."""
    import yaml

    out = {}
    for folder in {f.parent for f in files}:
        doc_path = folder / "chart.yaml"
        if not doc_path.exists():
            continue
        try:
            doc = yaml.safe_load(doc_path.read_text())
            for v in doc.get("views", []):
                out[str(folder / v["image"])] = float(v["exposure_s"]) * float(v.get("gain", 1.0) or 1.0)
        except (yaml.YAMLError, KeyError, TypeError, ValueError, AttributeError):
            raise CalibCommandError(f"{doc_path}: expected views: [{{image, exposure_s, gain}}]") from None
    return out


@calib.command("colour")
@click.option("--camera", required=True, help="Rig camera the images are of.")
@click.argument("inputs", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option("--reference", type=click.Choice(["xrite2014", "xrite2005", "srgb8"]), default="xrite2014",
              show_default=True, help="Reference colours: X-Rite's CIELAB (after / before Nov 2014, via "
                                      "colour-science) or the commonly published 8-bit sRGB list.")
@click.option("--matrix", is_flag=True, help="Fit a 3×3 matrix plus offset too (and write it to the rig).")
@click.option("--corners", default=None, metavar="X1,Y1,...,X4,Y4",
              help="Centres of the dark-skin, bluish-green, black and white patches, when detection fails.")
@click.option("--max-frames", default=10, show_default=True, type=click.IntRange(1, 100),
              help="From a recording: at most this many frames with the chart.")
@click.option("--fps", default=30.0, show_default=True, type=click.FloatRange(0.1, 1000),
              help="Frame rate for a camera new to the rig.")
@_common
def colour_cmd(camera: str, inputs: tuple[Path, ...], reference: str, matrix: bool, corners: str | None,
               max_frames: int, fps: float, rig_path: Path | None, out: Path | None, report: Path | None,
               as_json: bool, force: bool) -> None:
    """Colour correction from photos of a 24-patch chart (IMAGES... | DIR | RECORDING.mcap): the chart found
    automatically (or from --corners), patch centres sampled robustly, reference = gain × measured + offset
    per channel (and a 3×3 matrix with --matrix), R² per channel, CIEDE2000 per patch before and after."""
    import cv2

    from calib.colour import ColourError, find_chart, fit_colour, parse_corners
    from calib.figures import chart_overlay, colour_regressions, colour_swatches

    started = time.perf_counter()
    pts = parse_corners(corners) if corners else None
    recording = inputs[0] if len(inputs) == 1 and _is_recording(inputs[0]) else None
    rig = _load_start_rig(rig_path, recording)
    _check_camera_name(camera)
    added = rig is not None and camera not in [c.name for c in rig.cameras]
    target = _rig_target(rig_path, out, list(inputs), force)
    views, images, missing, undecodable = [], {}, [], 0
    if recording is not None:
        from .calib_recording import camera_frames

        with _progress(None, f"chart in {camera}", "frame") as bar:
            for k, (stamp, jpeg, exposure) in enumerate(camera_frames(recording, camera)):
                bar.update(1)
                if k % 5:
                    continue
                img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
                if img is None:  # a damaged frame
                    undecodable += 1
                    continue
                view = find_chart(img, f"{recording.name}@{stamp:.3f}", pts, exposure)
                if view is not None:
                    views.append(view)
                    images[view.name] = img
                if len(views) >= max_frames:
                    break
        size = next(iter(images.values())).shape if images else None
    else:
        files = _images_in(inputs)
        exposures = _chart_exposures(files)
        size = None
        with _progress(len(files), "chart", "image") as bar:
            for f in files:
                img = cv2.imread(str(f), cv2.IMREAD_COLOR)
                bar.update(1)
                if img is None:
                    raise CalibCommandError(f"{f}: not an image OpenCV can read")
                if size is not None and img.shape != size:
                    raise CalibCommandError(f"{f}: {img.shape[1]}×{img.shape[0]}, the others are {size[1]}×{size[0]}")
                size = img.shape
                view = find_chart(img, f.name, pts, exposures.get(str(f)))
                if view is None:
                    missing.append(f.name)
                else:
                    views.append(view)
                    images[view.name] = img
    if not views:
        damaged = f" ({undecodable} frames could not be decoded)" if undecodable else ""
        raise ColourError(f"no 24-patch chart found in {len(missing) or 'any'} image{'s' if len(missing) != 1 else ''} "
                          f"of {camera}{damaged}: the whole chart must be in view, evenly lit, patches ≥ 20 px; "
                          f"or give --corners")
    fit = fit_colour(views, camera, reference, matrix)
    height, width = size[:2]
    rig, cam = _camera_from(rig, camera, width, height, fps)
    if (cam.width, cam.height) != (width, height):
        raise CalibCommandError(f"images are {width}×{height}, the rig's {camera} is {cam.width}×{cam.height}")
    rig = _replace_camera(rig, fit.apply(cam))
    folder = _report_dir(report, target, f"colour-{camera}", list(inputs))
    colour_regressions(fit, folder / "regression.png")
    colour_swatches(fit, folder / "patches.png")
    first = views[0]
    chart_overlay(images[first.name], first.quads, folder / "chart_found.png")
    _write_rig(rig, target)
    s = fit.summary()
    lines = [f"{camera}: {len(views)} chart image{'s' if len(views) != 1 else ''} ({len(missing)} without a chart), "
             f"{int(fit.used.sum())} of 24 patches fitted against {reference}",
             "  reference = gain × measured + offset: " + ", ".join(
                 f"{ch} {g:.4f}×m {'+' if o >= 0 else '−'} {abs(o):.4f} (R² {r:.4f})"
                 for ch, g, o, r in zip("RGB", fit.gains, fit.offsets, fit.r2))]
    if fit.matrix is not None:
        lines.append(f"  3×3 matrix: R² {', '.join(f'{v:.4f}' for v in fit.r2_matrix)} (written to the rig)")
    lines.append(f"  CIEDE2000 to the reference, median over patches: {np.median(fit.delta_e_before):.2f} before, "
                 f"{np.median(fit.delta_e_after):.2f} after (max {fit.delta_e_after.max():.2f})")
    exposure = f"{fit.exposure:.6g} s" if fit.exposure is not None else "not known (no chart.yaml / exposure topic)"
    lines.append(f"  exposure × gain of the chart frames: {exposure}")
    if fit.reversed_order:
        lines.append("  note: the chart was read upside down; the patches were taken in reverse order")
    lines.append(f"rig: {target} ({camera} colour {'updated' if target == rig_path else 'written'})")
    if added:
        lines.append(f"  note: {camera} is new to the rig, which had {', '.join(c.name for c in rig.cameras[:-1])}: "
                     f"added (check the name if it should be one of those)")
    _finish({"command": "colour", **s, "images_without_chart": missing, "rig": str(target)}, lines, folder, as_json,
            started)


# --------------------------------------------------------------------------------------------- extrinsic


@calib.command("extrinsic")
@click.argument("recording", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--keep-intrinsics", is_flag=True,
              help="Do not refine K and D (when they come from `calib intrinsics` and should stay).")
@click.option("--no-image-check", is_flag=True, help="Skip the per-camera image alignment check (faster).")
@click.option("--workdir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Keep the SfM database and images here (default: a temporary folder).")
@_common
def extrinsic_cmd(recording: Path, keep_intrinsics: bool, no_image_check: bool, workdir: Path | None,
                  rig_path: Path | None, out: Path | None, report: Path | None, as_json: bool, force: bool) -> None:
    """Targetless LiDAR–camera calibration of every camera from one `calib` recording (the rig still, then
    moved and turned between holds): SfM over all cameras, hand–eye with the LiDAR's motion, registration
    to the LiDAR's surfaces, bundle adjustment in the LiDAR frame, and checks; refuses a result that fails
    them, saying why and what to record differently."""
    import tempfile

    from calib.extrinsics import ExtrinsicError, calibrate_extrinsics

    from .calib_recording import read_capture, visibility

    started = time.perf_counter()
    rig = _load_start_rig(rig_path, recording)
    target = _rig_target(rig_path, out, [recording], force)
    steps = ["capture", "calibration"]
    with _progress(len(steps), "extrinsic", "step") as bar:
        def say(msg: str) -> None:
            bar.set_postfix_str(msg[:60])

        capture = read_capture(recording, rig, progress=say)
        bar.update(1)
        with tempfile.TemporaryDirectory(prefix="litmap-sfm-") as tmp:
            work = workdir or Path(tmp)
            work.mkdir(parents=True, exist_ok=True)
            result = calibrate_extrinsics(capture, work, refine_intrinsics=not keep_intrinsics,
                                          visibility=visibility, check_images=not no_image_check, log=say)
        bar.update(1)
    folder = _report_dir(report, target, "extrinsic", [recording])
    _extrinsic_figures(capture, result, folder)
    s = result.summary()
    lines = [f"{recording.name}: {result.holds} holds, SfM registered {s['sfm']['registered']} of {s['sfm']['images']} "
             f"images ({s['sfm']['points']} points, {s['sfm']['reprojection_px']:.2f} px); hand–eye rotation "
             f"residual {result.hand_eye.get('rotation_residual_deg', float('nan')):.3f}°; "
             f"{result.registration['anchored']} points on LiDAR surfaces; {result.clusters} object clusters"]
    for c in result.cameras.values():
        moved = c.moved()
        chk = c.image_check
        check = (f"image check moves it {chk['moved_deg']:.3f}° / {chk['moved_mm']:.1f} mm" if "moved_deg" in chk
                 else f"image check skipped ({chk.get('skipped')})")
        share = "n/a" if c.object_share is None else f"{100 * c.object_share:.0f} %"
        lines.append(f"  {c.name}: {'ok' if c.passed else 'FAILED'} ({c.confidence} confidence): reprojection "
                     f"{c.reprojection_px:.2f} px, {c.anchored} points on LiDAR surfaces, object points matched "
                     f"{share}, {check}" + ("" if moved is None else
                                           f"; moved {1000 * moved[0]:.1f} mm / {moved[1]:.2f}° from the start rig"))
        lines += [f"    problem: {p}" for p in c.problems]
    lines += [f"  refused: {r}" for r in result.refused]
    summary = {"command": "extrinsic", **s, "rig": str(target) if result.passed else None}
    if not result.passed:
        _finish(summary, lines, folder, as_json, started)
        raise ExtrinsicError("calibration refused, rig not written: " + "; ".join(result.problems()))
    _write_rig(result.rig, target)
    lines.append(f"rig: {target} ({len(result.cameras)} cameras {'updated' if target == rig_path else 'written'})")
    _finish(summary, lines, folder, as_json, started)


def _extrinsic_figures(capture, result, folder: Path) -> None:
    import cv2

    from calib.edges import project_points
    from calib.figures import depth_overlay, extrinsic_top_view, side_by_side

    h0 = capture.holds[0]
    scan = capture.scans[h0.hold.scans[len(h0.hold.scans) // 2]]
    xyz = scan.xyz.astype(np.float64)
    start = {c.name: c for c in capture.rig.cameras}
    for name, c in result.cameras.items():
        if name not in h0.images:
            continue
        img = h0.images[name]
        panels = []
        for t, cam in ((start[name].T_cam_lidar, start[name]), (c.T_cam_lidar, replace(start[name], K=c.K, D=c.D))):
            if t is None:
                panels.append(img.copy())
                continue
            uv, inside = project_points(xyz, t, cam)
            depth = np.linalg.norm(xyz @ t[:3, :3].T + t[:3, 3], axis=1)
            panels.append(depth_overlay(img, uv, depth, inside))
        cv2.imwrite(str(folder / f"overlay_{name}.png"),
                    side_by_side(panels[0], panels[1], ("start rig", "calibrated")))
    if result.points_world is not None:
        extrinsic_top_view(result.points_world, capture.still.points,
                           {n: c.T_cam_lidar for n, c in result.cameras.items()}, folder / "top_view.png")


# ------------------------------------------------------------------------------------------------ refine


@calib.command("refine")
@click.argument("source", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--image", "images", multiple=True, metavar="CAMERA=IMAGE",
              help="With a scan file: a photo and the rig camera that took it; repeat for more cameras.")
@click.option("--cameras", default=None, help="Comma-separated cameras to refine (default: all that have data).")
@click.option("--rotations", default=3, show_default=True, type=click.IntRange(1, 50),
              help="From a recording: rotations (spread over it) aligned together.")
@click.option("--translation", type=click.Choice(["auto", "free", "fixed"]), default="auto", show_default=True,
              help="auto: move the translation against a weak pull back to the rig's (it stays put where a frame "
                   "cannot measure it); free: no pull; fixed: rotation only.")
@_common
def refine_cmd(source: Path, images: tuple[str, ...], cameras: str | None, rotations: int, translation: str,
               rig_path: Path | None, out: Path | None, report: Path | None, as_json: bool, force: bool) -> None:
    """Re-align cameras that moved a little since calibration (RECORDING.mcap | SCAN --image CAMERA=IMAGE ...):
    LiDAR intensity and depth edges aligned with each camera's image, from the rig's values; reports how far
    each camera moved, whether the result scores better and whether the image's two halves, aligned alone,
    agree on it; the rig is updated only where both hold."""
    from calib.edges import View, align, check_halves, image_levels, lidar_points
    from calib.figures import depth_overlay, side_by_side

    started = time.perf_counter()
    if rig_path is None and not _is_recording(source):
        raise CalibCommandError("a scan and photos need --rig rig.yaml: refine starts from the rig's values")
    rig = load_rig(rig_path) if rig_path is not None else _recording_rig(source)
    if rig is None:
        raise CalibCommandError(f"{source}: the recording carries no rig of its own: give --rig rig.yaml")
    target = _rig_target(rig_path, out, [source], force)
    pairs = _refine_data(source, images, rig, rotations)  # camera → list of (scan, image)
    wanted = [c.strip() for c in cameras.split(",")] if cameras else list(pairs)
    for w in wanted:
        if w not in pairs:
            raise CalibCommandError(f"no data for camera {w!r} (have {', '.join(pairs) or 'none'})")
    folder = _report_dir(report, target, "refine", [source])
    from .calib_recording import visibility

    results, lines = {}, []
    new_rig = rig
    import cv2

    with _progress(len(wanted), "refine", "camera") as bar:
        for name in wanted:
            cam = _rig_camera(rig, name)
            if not cam.calibrated:
                raise CalibCommandError(f"rig camera {name} has no K, D and T_cam_lidar to start from")
            views, scans = [], []
            for scan, img in pairs[name]:
                views.append(View(lidar_points(scan.xyz, scan.ring, scan.azimuth, scan.intensity), image_levels(img)))
                scans.append(scan)

            def vis(t, cam=cam, scans=scans):
                c = replace(cam, T_cam_lidar=t)
                return [visibility(c, s) for s in scans]

            res = align(views, cam, cam.T_cam_lidar, visibility=vis, translation=translation)
            if res.scored_better:  # a higher score alone is not enough: the halves must agree on the turn
                res.halves = check_halves(views, cam, cam.T_cam_lidar, res.t_cam_lidar, visibility=vis)
            results[name] = res
            bar.update(1)
            if res.improved:
                new_rig = _replace_camera(new_rig, replace(cam, T_cam_lidar=res.t_cam_lidar))
            scan, img = pairs[name][0]
            xyz = scan.xyz.astype(np.float64)
            panels = []
            from calib.edges import project_points

            for t in (cam.T_cam_lidar, res.t_cam_lidar):
                uv, inside = project_points(xyz, t, cam)
                panels.append(depth_overlay(img, uv, np.linalg.norm(xyz @ t[:3, :3].T + t[:3, 3], axis=1), inside))
            cv2.imwrite(str(folder / f"overlay_{name}.png"), side_by_side(panels[0], panels[1], ("rig", "refined")))
            s = res.summary()
            kept = (f"; translation barely measured along {','.join(s['translation_kept'])}"
                    if s["translation_kept"] else "")
            verdict = ("better: written" if res.improved else
                       f"not trusted, kept the rig: {res.halves.reason()}" if res.scored_better and res.halves else
                       "not better: kept the rig")
            lines.append(f"  {name}: moved {s['moved_mm']:.1f} mm / {s['moved_deg']:.3f}°; score "
                         f"{s['score_start']:.3f} → {s['score']:.3f} ({verdict}){kept}")
    improved = [n for n, r in results.items() if r.improved]
    if improved:
        _write_rig(new_rig, target)
    lines.insert(0, f"{source.name}: {len(wanted)} camera{'s' if len(wanted) != 1 else ''} aligned "
                    f"({sum(len(pairs[n]) for n in wanted)} scan–image pairs)")
    lines.append(f"rig: {target} ({len(improved)} camera{'s' if len(improved) != 1 else ''} updated)" if improved else
                 "rig: unchanged (no camera scored better)")
    _finish({"command": "refine", "cameras": {n: r.summary() for n, r in results.items()},
             "rig": str(target) if improved else None}, lines, folder, as_json, started)


@calib.command("latency")
@click.argument("recording", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--cameras", default=None, help="Comma-separated cameras (default: every calibrated camera).")
@click.option("--max-lag", default=150.0, show_default=True, type=click.FloatRange(30.0, 1000.0),
              help="Longest latency searched (ms).")
@_common
def latency_cmd(recording: Path, cameras: str | None, max_lag: float, rig_path: Path | None, out: Path | None,
                report: Path | None, as_json: bool, force: bool) -> None:
    """Each camera's stamp latency (the rig's latency_s) from a recording of the rig moving (a walk, a turn):
    the LiDAR, posed by the odometry at trial lags before each frame's stamp, is scored against the image;
    the best lag is how late the camera stamps its frames. Needs a calibrated rig (K, D, T_cam_lidar)."""
    from calib.figures import latency_scores
    from calib.latency import estimate
    from recorder.recording import RecordingReader

    from .calib_recording import camera_frames

    started = time.perf_counter()
    rig = load_rig(rig_path) if rig_path is not None else _recording_rig(recording)
    if rig is None:
        raise CalibCommandError(f"{recording}: the recording carries no rig of its own: give --rig rig.yaml")
    _need_calibrated(rig)
    target = _rig_target(rig_path, out, [recording], force)
    with RecordingReader(recording) as reader:
        recorded = set(reader.cameras())
    wanted = [c.strip() for c in cameras.split(",")] if cameras else \
        [c.name for c in rig.cameras if c.calibrated and c.name in recorded]
    if not wanted:
        raise CalibCommandError(f"{recording}: no image topic of a calibrated rig camera in the recording")
    for name in wanted:
        if not _rig_camera(rig, name).calibrated:
            raise CalibCommandError(f"rig camera {name} has no K, D and T_cam_lidar")
        if name not in recorded:
            raise CalibCommandError(f"{recording}: no image topic of camera {name} in the recording")
    folder = _report_dir(report, target, "latency", [recording])
    # the camera-aided odometry, its frames timed by their stamps as recorded: the LiDAR alone drifts along a
    # corridor, which is where the side cameras see the motion (a second pass with the latencies found
    # measured no better: 1.6–4.3 against 0.4–2.5 ms off on the field walk)
    plain = replace(rig, cameras=tuple(replace(c, latency_s=0.0) for c in rig.cameras))
    rotations, poses = _latency_odometry(recording, plain)
    span = (max(poses.times[0], rotations[0].t0), poses.times[-1])
    results = {}
    with _progress(len(wanted), "latency", "camera") as bar:
        for name in wanted:
            frames = ((t, jpeg) for t, jpeg, _exposure in camera_frames(recording, name))
            results[name] = estimate(_rig_camera(rig, name), frames, rotations, poses, span, max_lag * 1e-3)
            bar.update(1)
    found = {n: r.latency_s for n, r in results.items() if r.latency_s is not None}
    new_rig = rig
    for name, latency in found.items():
        new_rig = _replace_camera(new_rig, replace(_rig_camera(rig, name), latency_s=latency))
    latency_scores(results, folder / "latency.png")
    lines = [f"{recording.name}: {len(rotations)} rotations registered"]
    for name, res in results.items():
        lines.append(f"  {name}: {res.latency_s * 1e3:.1f} ms (from {res.frames} frames while the rig moved)"
                     if res.latency_s is not None else f"  {name}: not found: {res.why}")
    if found:
        _write_rig(new_rig, target)
        lines.append(f"rig: {target} ({len(found)} camera{'s' if len(found) != 1 else ''} updated)")
    else:
        lines.append("rig: unchanged (no latency found)")
    _finish({"command": "latency", "rig": str(target) if found else None, "rotations": len(rotations),
             "cameras": {n: {"latency_ms": None if r.latency_s is None else round(r.latency_s * 1e3, 1),
                             "frames": r.frames,
                             "why": r.why or None, "lags_ms": (r.lags_s * 1e3).tolist(), "scores": r.scores.tolist()}
                         for n, r in results.items()}}, lines, folder, as_json, started)


def _latency_odometry(recording: Path, rig: Rig):
    """The recording's rotations registered (points in the world, deskewed) and the trajectory."""
    from calib.latency import Rotation

    from .pipeline import Pipeline

    pipeline = Pipeline.open(recording, rig, enhance="off", resolution="full", colour_map=None, colouring=False)
    rotations = []
    with _progress(None, "odometry", "rotation") as bar:
        for step in pipeline.run():
            scan = step.rotation.scan
            if len(scan) and scan.index > 0:  # (the first is registered against nothing)
                rotations.append(Rotation(scan.ring, scan.azimuth, scan.intensity.astype(np.float64),
                                          pipeline.odometry.world_points(scan).copy(), float(scan.time.min()),
                                          float(scan.time.max())))
            bar.update(1)
    if len(rotations) < 3:
        raise CalibCommandError(f"{recording}: {len(rotations)} LiDAR rotations; a latency needs a few seconds "
                                "of the rig moving")
    return rotations, pipeline.odometry.trajectory


def _streams(recording: Path, rig: Rig, unscored: bool = False):
    """The recording's rotations with their synced frames; `unscored`: the nearest frames without the blur test
    (said on stderr), for when no frame passed it (webcams whose ISP smooths every frame below the threshold)."""
    from .streams import RecordingStreams

    streams = RecordingStreams(recording, rig=rig)
    if unscored:
        click.echo(f"litmap: note: no frame passed the blur test (fusion.blur_threshold "
                   f"{rig.fusion.blur_threshold:g}); taking each rotation's nearest frames unscored", err=True)
        streams.still = True
    return streams


def _rotation_from(streams, k: int, reasons: dict[str, str]):
    """(index, rotation) of the first rotation from the k-th on that has a frame; None when none has (and
    `reasons` then says, per camera, why it had none)."""
    for i, rot in enumerate(streams.rotations()):
        if i >= k:
            if rot.frames:
                return i, rot
            _note_reasons(reasons, rot.missing)
    return None


def _note_reasons(reasons: dict[str, str], missing: dict[str, str]) -> None:
    """Each camera's latest reason for having no frame, except that "blurred" stays once said: frames were
    there, and the retry without the blur test is for exactly that."""
    for name, why in missing.items():
        if reasons.get(name) != "blurred":
            reasons[name] = why


def _need_calibrated(rig: Rig) -> None:
    if not any(c.calibrated for c in rig.cameras):
        raise CalibCommandError("the rig has no camera with intrinsics and a mounting (K, D, T_cam_lidar): "
                                "calibrate it first (calib intrinsics, calib extrinsic)")


def _no_rotation(recording: Path, streams) -> str:
    why = f" ({streams.problems[0]})" if streams.problems else ""
    return f"{recording}: no LiDAR rotation in the recording{why}"


def _no_frames(recording: Path, reasons: dict[str, str]) -> str:
    why = "; ".join(f"{name}: {reason}" for name, reason in reasons.items())
    return (f"{recording}: no rotation has a frame of a calibrated camera within the sync window"
            + (f" ({why})" if why else ""))


def _refine_data(source: Path, images: tuple[str, ...], rig: Rig, rotations: int):
    """camera → [(scan, image)] from a recording (`rotations` spread over it, each with its synced frames; a
    camera without a frame at one takes the next rotation it has one at) or from one scan file and photos."""
    import cv2

    out: dict[str, list] = {}
    _need_calibrated(rig)
    if _is_recording(source):
        if images:
            raise CalibCommandError("--image goes with a scan file, not a recording")
        reasons: dict[str, str] = {}  # why a camera had no frame, from the rotations
        for unscored in (False, True):
            if unscored and "blurred" not in reasons.values():
                break  # the blur test was not what kept the frames out
            streams = _streams(source, rig, unscored)
            n = sum(1 for _ in streams.source.scans(streams.model)) if rotations > 1 else 1
            picks = set(np.linspace(0, max(n - 1, 0), min(rotations, max(n, 1))).round().astype(int).tolist())
            owed: dict[str, int] = {c.name: 0 for c in rig.cameras}  # picks a camera had no frame at yet
            rotated = False
            for k, rot in enumerate(streams.rotations()):
                rotated = True
                _note_reasons(reasons, rot.missing)
                if k in picks:
                    owed = {name: due + 1 for name, due in owed.items()}
                for name, frame in rot.frames.items():  # a camera without a frame at a pick takes its next one
                    if owed.get(name, 0) > 0:
                        out.setdefault(name, []).append((rot.scan, frame.image))
                        owed[name] -= 1
            if out:
                return out
            if not rotated:
                raise CalibCommandError(_no_rotation(source, streams))
        raise CalibCommandError(_no_frames(source, reasons))
    from .colourise import load_image
    from .pointclouds import read_scan

    if not images:
        raise CalibCommandError("a scan file needs its photos: --image CAMERA=IMAGE (repeat per camera)")
    scan = read_scan(source)
    for value in images:
        name, sep, path = value.partition("=")
        if not sep or not name or not path:
            raise CalibCommandError(f"--image: expected CAMERA=IMAGE, got {value!r}")
        if not Path(path).is_file():
            raise CalibCommandError(f"--image: {path}: no such file")
        cam = _rig_camera(rig, name)
        img = load_image(Path(path))
        if (img.shape[1], img.shape[0]) != (cam.width, cam.height):
            raise CalibCommandError(f"{path}: image is {img.shape[1]}×{img.shape[0]}, the rig's {name} is "
                                    f"{cam.width}×{cam.height}")
        out[name] = [(scan, img if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))]
    return out


# ---------------------------------------------------------------------------------------------- coverage


PAPER_BLIND_RADIUS_M = 1.31


@calib.command("coverage")
@click.argument("rig_file", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--report", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Report folder (default RIG-report/coverage beside the rig).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def coverage_cmd(rig_file: Path, report: Path | None, as_json: bool) -> None:
    """Where the rig's cameras see all 360° (DESIGN.md Eq. 1): per neighbouring pair the radius where their
    inner FOV edges meet and the angle they overlap (or leave blind), the radius beyond which every azimuth
    is seen, and a top-view PNG like the paper's Figure 2 (whose rig gives 1.31 m)."""
    from calib.coverage import MAX_TILT_DEG, blind_radius, pair_coverage, sideways_cameras, tilt_deg
    from calib.figures import coverage_top_view

    started = time.perf_counter()
    rig = load_rig(rig_file)
    cams = sideways_cameras(rig)
    tilted = {c.name: tilt_deg(c) for c in rig.cameras if c.calibrated and c not in cams}
    if len(cams) < 2:
        why = "".join(f"; {n} looks {abs(t):.0f}° {'up' if t > 0 else 'down'}" for n, t in tilted.items())
        raise RigError(f"{rig_file}: coverage needs 2 or more cameras with K, D and T_cam_lidar looking within "
                       f"{MAX_TILT_DEG:g}° of the horizontal; it has {len(cams)}{why}")
    pairs = pair_coverage(rig)
    radius = blind_radius(rig)
    folder = _report_dir(report, rig_file, "coverage", [rig_file])
    coverage_top_view(rig, pairs, folder / "coverage.png", paper_m=PAPER_BLIND_RADIUS_M)
    lines = [f"{rig_file.name}: {len(cams)} cameras"]
    lines += [f"  {n} left out: it looks {abs(t):.0f}° {'up' if t > 0 else 'down'} from the horizontal (more than "
              f"{MAX_TILT_DEG:g}°), so it covers no azimuth of Eq. 1's plane" for n, t in tilted.items()]
    for p in pairs:
        if p.gap_deg < 0:
            lines.append(f"  {p.left} → {p.right}: views overlap {-p.gap_deg:.2f}°, inner edges meet "
                         f"{p.radius_m:.3f} m from the LiDAR axis")
        else:
            lines.append(f"  {p.left} → {p.right}: a {p.gap_deg:.2f}° wedge no camera ever sees")
    full = f"{radius:.3f} m" if math.isfinite(radius) else "never (a blind wedge)"
    lines.append(f"  every azimuth seen beyond {full} (the paper's rig: {PAPER_BLIND_RADIUS_M:.2f} m)")
    _finish({"command": "coverage", "blind_radius_m": radius, "paper_blind_radius_m": PAPER_BLIND_RADIUS_M,
             "left_out": {n: f"looks {t:+.1f}° from the horizontal" for n, t in tilted.items()},
             "pairs": [{"left": p.left, "right": p.right, "radius_m": p.radius_m, "overlap_deg": -p.gap_deg}
                       for p in pairs]}, lines, folder, as_json, started)


# ------------------------------------------------------------------------------------------------- check


@calib.command("check")
@click.argument("recording", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--rig", "rig_path", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help="Rig to check (default: the recording's own).")
@click.option("--rotation", default=None, type=click.IntRange(0), help="Rotation to draw (default: the middle one).")
@click.option("--report", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Report folder (default RIG-report/check beside the rig, or calib-report/check).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def check_cmd(recording: Path, rig_path: Path | None, rotation: int | None, report: Path | None, as_json: bool) -> None:
    """Per camera, one rotation's LiDAR points drawn over the camera's frame, coloured by depth (near blue,
    far red), as PNGs a person can judge; and how far aligning intensity and edges would move each camera."""
    import cv2

    from calib.edges import View, align, image_levels, lidar_points, project_points
    from calib.figures import depth_overlay

    from .calib_recording import visibility

    started = time.perf_counter()
    rig = load_rig(rig_path) if rig_path is not None else _recording_rig(recording)
    streams = _streams(recording, rig)
    _need_calibrated(streams.rig)
    n = sum(1 for _ in streams.source.scans(streams.model))
    if n == 0:
        raise CalibCommandError(_no_rotation(recording, streams))
    k = n // 2 if rotation is None else rotation
    if k >= n:
        raise CalibCommandError(f"--rotation {k}: the recording has {n} rotations")
    reasons: dict[str, str] = {}
    found = _rotation_from(streams, k, reasons)
    if found is None and "blurred" in reasons.values():
        found = _rotation_from(_streams(recording, rig, unscored=True), k, reasons)
    if found is None:
        raise CalibCommandError(_no_frames(recording, reasons))
    k, rot = found
    folder = _report_dir(report, rig_path, "check", [recording])
    lines, cams = [f"{recording.name}: rotation {k} of {n} ({len(rot.scan)} points)"], {}
    xyz = rot.scan.xyz.astype(np.float64)
    bar = _progress(len(rot.frames), "check", "camera")
    for name, frame in rot.frames.items():
        bar.update(1)
        cam = _rig_camera(rig, name)
        vis = visibility(cam, rot.scan)
        uv, inside = project_points(xyz, cam.T_cam_lidar, cam)
        depth = np.linalg.norm(xyz @ cam.T_cam_lidar[:3, :3].T + cam.T_cam_lidar[:3, 3], axis=1)
        cv2.imwrite(str(folder / f"check_{name}.png"), depth_overlay(frame.image, uv, depth, inside & vis))
        try:
            res = align([View(lidar_points(rot.scan.xyz, rot.scan.ring, rot.scan.azimuth, rot.scan.intensity),
                              image_levels(frame.image))], cam, cam.T_cam_lidar, step_deg=0.3, step_cm=1.0,
                        visibility=lambda t, c=cam: [visibility(replace(c, T_cam_lidar=t), rot.scan)], local=True)
            cams[name] = {"points_drawn": int((inside & vis).sum()), **res.summary()}
            lines.append(f"  {name}: {int((inside & vis).sum())} points drawn; aligning intensity and edges would move "
                         f"it {res.moved_deg:.3f}° / {1000 * res.moved_m:.1f} mm")
        except ValueError as err:
            cams[name] = {"points_drawn": int((inside & vis).sum()), "alignment": str(err)}
            lines.append(f"  {name}: {int((inside & vis).sum())} points drawn; {err}")
    bar.close()
    missing = [f"{name} ({why})" for name, why in rot.missing.items()]
    if missing:
        lines.append("  no frame: " + ", ".join(missing))
    _finish({"command": "check", "rotation": k, "cameras": cams, "missing": rot.missing}, lines, folder, as_json,
            started)
