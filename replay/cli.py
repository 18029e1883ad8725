"""The `litmap` command. Subcommands import what they need when they run, so `litmap record` and every
`--help` start fast and never load the processing stack."""

from __future__ import annotations

import importlib
import json
import os
import sys
from pathlib import Path
from typing import ClassVar

import click

from recorder.cli_types import PORT, Number

USER_ERRORS = (
    "recorder.recording.RecordingError",
    "recorder.recording.output.OutputError",
    "calib.rig.RigError",
    "recorder.imports.ImportFormatError",
    "recorder.velodyne.calibration.CalibrationError",
    "calib.lidar_models.UnknownModelError",
    "replay.source.SourceError",
    "fusion.enhance.runtime.EnhancerError",
)


def _is_user_error(err: BaseException) -> bool:
    if isinstance(err, (OSError, ValueError)):
        return True
    for qualified in USER_ERRORS:
        module, name = qualified.rsplit(".", 1)
        cls = getattr(sys.modules.get(module), name, None)
        if cls is not None and isinstance(err, cls):
            return True
    return False


class LitmapGroup(click.Group):
    """Turns errors into one line on stderr: what is wrong and where, never a traceback.

    Commands that live with their packages are imported only when run (or asked for `--help`), so
    `litmap record` never loads the simulator's open3d, and `litmap --help` loads nothing at all.
    """

    lazy: ClassVar[dict[str, tuple[str, str]]] = {
        "record": ("recorder.record.command:record", "Record Velodyne UDP and cameras into MCAP files."),
        "recover": ("recorder.record.command:recover", "Salvage every complete message of a cut recording."),
        "replay-udp": ("recorder.record.command:replay_udp",
                       "Send recorded Velodyne packets over UDP with their original timing."),
        "sim": ("recorder.sim.command:sim", "The simulated rig: recordings, checkerboards, colour charts."),
        "calib": ("replay.calib_commands:calib",
                  "Calibrate the rig: intrinsics, colour, extrinsic (targetless), refine, coverage, check."),
    }

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(self.lazy))

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name in self.lazy and name not in self.commands:
            module, attr = self.lazy[name][0].split(":")
            command = getattr(importlib.import_module(module), attr)
            self.add_command(command, name)
        return super().get_command(ctx, name)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, self.lazy[name][1] if name in self.lazy and name not in self.commands
                 else self.commands[name].get_short_help_str(60)) for name in self.list_commands(ctx)]
        with formatter.section("Commands"):
            formatter.write_dl(rows)

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):  # noqa: ANN001, ANN201
        """Click's main, with usage errors in the one-line `litmap: error: …` form of every other error."""
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click.exceptions.Abort:
            click.echo("litmap: aborted", err=True)
            sys.exit(1)
        except click.ClickException as err:
            names, ctx = [], err.ctx if isinstance(err, click.UsageError) else None
            while ctx is not None and ctx.parent is not None:  # the subcommand, without the program name
                names.append(ctx.info_name or "")
                ctx = ctx.parent
            where = " ".join(reversed(names))
            message = " ".join(err.format_message().split())
            click.echo(f"litmap: error: {where + ': ' if where else ''}{message}", err=True)
            sys.exit(err.exit_code)
        sys.exit(rv if isinstance(rv, int) else 0)

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except (click.ClickException, click.exceptions.Exit, click.Abort, KeyboardInterrupt):
            raise
        except Exception as err:  # noqa: BLE001 - the user gets one line, developers the traceback
            if os.environ.get("LITMAP_DEBUG"):
                raise
            kind = "error" if _is_user_error(err) else f"internal error ({type(err).__name__})"
            click.echo(f"litmap: {kind}: {' '.join(str(err).split())}", err=True)  # one line, whatever the text
            if kind != "error":
                click.echo("litmap: set LITMAP_DEBUG=1 to see the traceback", err=True)
            ctx.exit(2)


def _progress(total: int | None, desc: str, unit: str, leave: bool = True):
    """A progress bar on stderr, shown on a terminal (or with LITMAP_PROGRESS set), else silent."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True, leave=leave,
                disable=not sys.stderr.isatty() and not os.environ.get("LITMAP_PROGRESS"))


@click.group(cls=LitmapGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="litmap")
def main() -> None:
    """litmap: record Velodyne LiDAR and cameras in the field, colour the points, build coloured maps."""


MODEL_HELP = "LiDAR model (VLP-16, Puck Hi-Res, VLP-32C, HDL-32E); overrides the packets' product byte."
FORCE_HELP = "Replace an existing output (never one of the inputs)."
SALVAGE_HELP = ("Read chunks that fail their CRC message by message instead of skipping them "
                "(their content is suspect; a warning says which).")


WARNINGS_OF_A_KIND = 3  # warnings that differ only in their numbers (a frame's time): this many, then a count


def _warn(problems: list[str]) -> None:
    import re

    kinds: dict[str, int] = {}
    for problem in dict.fromkeys(problems):
        kind = re.sub(r"\d+(\.\d+)?", "…", problem)
        kinds[kind] = kinds.get(kind, 0) + 1
        if kinds[kind] <= WARNINGS_OF_A_KIND:
            click.echo(f"litmap: warning: {problem}", err=True)
    for kind, n in kinds.items():
        if n > WARNINGS_OF_A_KIND:
            click.echo(f"litmap: warning: {n - WARNINGS_OF_A_KIND} more of: {kind}", err=True)


@main.command("import")
@click.argument("source", type=click.Path(exists=True, path_type=Path))
@click.option("-o", "--out", "out", required=True, type=click.Path(path_type=Path), help="MCAP file to write.")
@click.option("--model", default=None, help=MODEL_HELP)
@click.option("--data-port", type=PORT, default=2368, show_default=True,
              help="UDP port of Velodyne data packets (pcap).")
@click.option("--position-port", type=PORT, default=8308, show_default=True,
              help="UDP port of position packets (pcap).")
@click.option("--force", is_flag=True, help=FORCE_HELP)
def import_cmd(source: Path, out: Path, model: str | None, data_port: int, position_port: int, force: bool) -> None:
    """Convert a pcap/pcapng capture or a ROS 1/ROS 2 bag into a litmap MCAP recording."""
    from recorder.imports import detect_format, import_recording
    from recorder.recording.output import check_output, replacing
    from recorder.velodyne import get_model

    check_output(out, [source], force=force)
    if model:
        model = get_model(model).name
    fmt = detect_format(source)
    kw = {"model": model}
    if fmt in ("pcap", "pcapng"):
        kw.update(data_port=data_port, position_port=position_port)
    with _progress(None, f"import {source.name}", "B") as bar, replacing(out) as partial:
        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        report = import_recording(source, partial, progress=progress, **kw)
    _warn(report.problems)
    ignored = [k for k in report.ignored if k.startswith("topic ")]
    if ignored:
        click.echo(f"litmap: note: not imported: {', '.join(ignored)}", err=True)
    parts = [f"{report.data_packets} data packets in {report.scans} scans",
             f"{report.position_packets} position packets", f"{report.images} images"]
    if report.ignored.get("invalid_packet"):
        parts.append(f"{report.ignored['invalid_packet']} invalid packets kept apart")
    state = [w for w, flag in (("truncated", report.truncated), ("damaged", report.damaged)) if flag]
    click.echo(f"{out}: {', '.join(parts)}" + (f" (input was {' and '.join(state)})" if state else ""))
    if report.data_packets:
        _warn_model_misfit(out, model)


def _warn_model_misfit(recording: Path, model: str | None) -> None:
    """Said at import, not first at replay: the model given, or else the packets' product byte (early VLP-16
    firmware says HDL-32E), is one the packet rate does not fit, so replaying will ask for --model."""
    from replay.source import SourceError, open_lidar

    try:
        open_lidar(recording).resolve_model(model)
    except SourceError as err:
        click.echo(f"litmap: warning: {err} (the recording keeps it: replay it with --model)", err=True)


@main.command()
@click.argument("recording", type=click.Path(exists=True, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print machine-readable JSON.")
@click.option("--model", default=None, help=MODEL_HELP)
@click.option("--salvage-suspect", is_flag=True, help=SALVAGE_HELP)
def info(recording: Path, as_json: bool, model: str | None, salvage_suspect: bool) -> None:
    """Topics, counts, time span, rates, gaps, packet loss, rotation rate, return mode and model of a
    recording (MCAP) or capture (pcap/pcapng); every chunk's CRC is checked."""
    from replay.info import format_info, recording_info

    result = recording_info(recording, model, salvage_suspect=salvage_suspect)
    click.echo(json.dumps(result, indent=2, default=str) if as_json else format_info(result))


@main.command()
@click.argument("recording", type=click.Path(exists=True, path_type=Path))
@click.option("-o", "--out", "out", required=True, type=click.Path(path_type=Path), help="Folder to write frames to.")
@click.option("--format", "fmt", type=click.Choice(["npz", "ply", "csv"]), default="npz", show_default=True)
@click.option("--model", default=None, help=MODEL_HELP)
@click.option("--calibration", type=click.Path(exists=True, path_type=Path), default=None,
              help="VeloView .xml or ROS .yaml per-laser calibration replacing the built-in table.")
@click.option("--cut-angle", type=Number(0, high=360, high_open=True, unit=" of degrees"), default=None,
              help="Azimuth (degrees) where rotations are cut; default: where the first packet started.")
@click.option("--time-source", type=click.Choice(["host", "sensor"]), default="host", show_default=True,
              help="Point times from receive stamps or from the sensor's own clock.")
@click.option("--force", is_flag=True, help="Replace the frames of an earlier export in the folder.")
@click.option("--salvage-suspect", is_flag=True, help=SALVAGE_HELP)
def export(recording: Path, out: Path, fmt: str, model: str | None, calibration: Path | None,
           cut_angle: float | None, time_source: str, force: bool, salvage_suspect: bool) -> None:
    """Write one file per rotation (x forward, y left, z up, metres), like VeloView's frame export."""
    from recorder.recording.output import check_output_folder
    from replay.export import export_scans

    old = check_output_folder(out, [recording], f"frame_*.{fmt}", force=force)
    with _progress(None, "export", "scan") as bar:
        report = export_scans(recording, out, fmt=fmt, model=model, calibration=calibration,
                              cut_angle=cut_angle, time_source=time_source, progress=bar.update,
                              salvage_suspect=salvage_suspect, replace=old)
    _warn(report.problems)
    click.echo(f"{out}: {len(report.files)} {fmt} frames, {report.points} points "
               f"(model {report.model}, from {report.model_source})")


@main.command()
@click.argument("recording", type=click.Path(exists=True, path_type=Path))
@click.option("-o", "--out", "out", required=True, type=click.Path(path_type=Path), help="The .rrd file to write.")
@click.option("--model", default=None, help=MODEL_HELP)
@click.option("--every", type=click.IntRange(1), default=1, show_default=True,
              help="Log every n-th scan only (smaller files).")
@click.option("--force", is_flag=True, help=FORCE_HELP)
@click.option("--salvage-suspect", is_flag=True, help=SALVAGE_HELP)
def review(recording: Path, out: Path, model: str | None, every: int, force: bool, salvage_suspect: bool) -> None:
    """Write a raw recording or capture to a Rerun .rrd: scans coloured by intensity, camera frames,
    on one timeline; open it with `rerun FILE.rrd` or the web viewer."""
    from recorder.recording.output import check_output, replacing
    from replay.review import write_review

    check_output(out, [recording], force=force)
    with _progress(None, "review", "scan") as bar, replacing(out) as partial:
        report = write_review(recording, partial, model=model, every=every, progress=bar.update,
                              salvage_suspect=salvage_suspect)
    _warn(report.problems)
    images = ", ".join(f"{n} {cam}" for cam, n in report.images.items()) or "no"
    click.echo(f"{out}: {report.scans} scans ({report.points} points, {report.model}), {images} camera frames")


@main.command("replay")
@click.argument("recordings", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("-o", "--out", "out", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="The .rrd file to write.")
@click.option("--rig", "rig_path", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help="Rig file (default: the one the recording carries).")
@click.option("--model", default=None, help=MODEL_HELP)
@click.option("--export", "exports", multiple=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Also write the map (map.ply, map.las, map.laz) or the trajectory (traj.csv, TUM format); "
                   "repeat for several.")
@click.option("--start", "start_s", type=float, default=None, help="Seconds after the first rotation to start at.")
@click.option("--end", "end_s", type=float, default=None, help="Seconds after the first rotation to stop at.")
@click.option("--enhance", type=click.Choice(["auto", "on", "off"]), default="auto", show_default=True,
              help="Low-light enhancement: auto enhances frames darker than the rig's dark_threshold.")
@click.option("--resolution", type=click.Choice(["half", "full"]), default="half",  # streams.RESOLUTIONS
              show_default=True, help="The resolution camera frames are decoded, enhanced and coloured at: half is a "
                                      "quarter of the pixels (the map's colours within about a CIEDE2000 unit), full "
                                      "as recorded.")
@click.option("--full", is_flag=True, help="Every scan and frame in the file (large), not a review file.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.option("--force", is_flag=True, help=FORCE_HELP)
def replay_cmd(recordings: tuple[Path, ...], out: Path, rig_path: Path | None, model: str | None,
               exports: tuple[Path, ...], start_s: float | None, end_s: float | None, enhance: str,
               resolution: str, full: bool, as_json: bool, force: bool) -> None:
    """Colour and map a recording (or the numbered files of a split recording, in order): a coloured
    KISS-ICP map, a ready-to-review .rrd, and the map as PLY/LAS for survey software."""
    import math

    from calib.rig import load_rig
    from recorder.recording.output import check_output, replacing
    from replay.export import MAP_SUFFIXES, TRAJECTORY_SUFFIXES
    from replay.run import replay_recording

    for name, value in (("--start", start_s), ("--end", end_s)):
        if value is not None and (not math.isfinite(value) or value < 0):
            raise click.BadParameter(f"must be a finite number of seconds ≥ 0, got {value}", param_hint=name)
    if start_s is not None and end_s is not None and end_s <= start_s:
        raise click.BadParameter(f"must be after --start ({start_s} s), got {end_s} s", param_hint="--end")
    for i, a in enumerate(recordings):
        if any(os.path.samefile(a, b) for b in recordings[:i]):
            raise click.BadParameter(f"{a} is given twice: the files of a split recording are each given once",
                                     param_hint="RECORDINGS")
    check_output(out, recordings, force=force)
    for path in exports:
        if path.suffix.lower() not in MAP_SUFFIXES + TRAJECTORY_SUFFIXES:
            raise click.BadParameter(f"{path}: the map is written as {', '.join(MAP_SUFFIXES)}, the trajectory as "
                                     f"{', '.join(TRAJECTORY_SUFFIXES)}", param_hint="--export")
        check_output(path, recordings, force=force, option="--export")
    rig = load_rig(rig_path) if rig_path else None
    with _progress(None, "replay", "s") as bar, replacing(out) as partial:
        def progress(done_s: float, wall_s: float, total_s: float) -> None:
            bar.total = round(total_s, 1) or None
            bar.set_postfix_str(f"{done_s / max(wall_s, 1e-9):.2f}× real time")
            bar.update(round(done_s, 1) - bar.n)

        summary = replay_recording(list(recordings), partial, rig=rig, model=model, start_s=start_s, end_s=end_s,
                                   full=full, exports=list(exports), enhance=enhance,
                                   resolution=resolution, progress=progress)
    summary.rrd_bytes = out.stat().st_size
    _warn(summary.warnings)
    if as_json:
        click.echo(json.dumps(summary.as_dict(), indent=2))
        return
    click.echo(f"{out}: {summary.rotations} rotations")
    click.echo(summary.table())
    for path in summary.exports:
        click.echo(f"  wrote {path}")


@main.command("enhance")
@click.argument("source", type=click.Path(exists=True, path_type=Path))
@click.option("-o", "--out", "out", required=True, type=click.Path(path_type=Path),
              help="An image (for one image), else a folder.")
@click.option("--mode", type=click.Choice(["auto", "on"]), default="auto", show_default=True,
              help="auto: only frames darker than --dark-threshold; on: every frame.")
@click.option("--dark-threshold", type=click.FloatRange(0.0, 1.0), default=0.12, show_default=True,
              help="Mean brightness (0..1) below which a frame counts as dark.")
@click.option("--frames", "as_frames", is_flag=True, help="For a recording: JPEG frames per camera, not MP4 videos.")
@click.option("--force", is_flag=True, help=FORCE_HELP)
def enhance_cmd(source: Path, out: Path, mode: str, dark_threshold: float, as_frames: bool, force: bool) -> None:
    """Low-light enhancement with litmap's model: an image, a folder of images, or a recording's camera
    frames (an MP4 per camera, smoothed over time as in the replay)."""
    from fusion.enhance import Enhancer
    from recorder.recording import MAGIC
    from recorder.recording.output import check_output
    from replay.enhance import IMAGE_SUFFIXES, enhance_images, enhance_recording

    check_output(out, [source], force=force)
    made = not out.exists()
    enhancer = Enhancer()
    if source.is_dir():
        inputs = sorted(p for p in source.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not inputs:
            raise click.UsageError(f"{source}: no images ({', '.join(IMAGE_SUFFIXES)}) in this folder")
        total = len(inputs)
    elif _head(source, len(MAGIC)) == MAGIC:
        inputs, total = None, None
    elif source.suffix.lower() in IMAGE_SUFFIXES:
        inputs, total = [source], 1
    else:
        raise click.UsageError(f"{source}: neither an image ({', '.join(IMAGE_SUFFIXES)}) nor a litmap recording")
    with _progress(total, "enhance", "frame") as bar:
        if inputs is None:
            report = enhance_recording(source, out, mode, dark_threshold, enhancer, as_frames, bar.update)
        else:
            report = enhance_images(inputs, out, mode, dark_threshold, enhancer, bar.update)
    _warn(report.skipped)
    if not report.written:
        if made and out.is_dir() and not any(out.iterdir()):
            out.rmdir()  # the folder this run made for its output
        raise click.UsageError(f"{source}: no frame could be read, nothing written"
                               + (f" ({report.skipped[0]})" if report.skipped else ""))
    click.echo(f"{out}: {report.enhanced} of {report.frames} frames enhanced, {len(report.written)} files written")


@main.command()
@click.argument("rrd", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--web", is_flag=True, help="Serve Rerun's web viewer on --bind for a browser instead of opening "
                                          "the native viewer.")
@click.option("--port", type=click.IntRange(1, 65534), default=9090, show_default=True,
              help="Web viewer port (the recording is served on the next port).")
@click.option("--bind", default="127.0.0.1", show_default=True,
              help="Address the web viewer listens on (another than 127.0.0.1 only when asked).")
def view(rrd: Path, web: bool, port: int, bind: str) -> None:
    """Open a .rrd in the Rerun viewer (native), or serve it to a browser with --web."""
    import errno
    import shutil
    import socket
    import subprocess
    from urllib.parse import quote

    head = _head(rrd, 4)
    if not head.startswith(RRD_MAGIC):
        raise click.UsageError(f"{rrd}: {'is empty' if not head else 'is not a Rerun recording (.rrd)'}; litmap replay "
                               "or litmap review writes one")
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    args = [exe, str(rrd)]
    if not web:  # the native viewer's own server: this machine only, as for --web
        if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise click.UsageError("no display here (neither DISPLAY nor WAYLAND_DISPLAY is set) for the native "
                                   "viewer: use --web and open the address it prints in a browser")
        args += ["--bind", "127.0.0.1"]
    else:
        grpc = port + 1
        for p in (port, grpc):
            with socket.socket() as probe:
                try:
                    probe.bind((bind, p))
                except OSError as err:
                    wrong_address = isinstance(err, socket.gaierror) or err.errno == errno.EADDRNOTAVAIL
                    raise click.UsageError(f"cannot listen on {bind}:{p} ({err.strerror}); choose another "
                                           f"{'--bind' if wrong_address else '--port'}") from None
        args += ["--serve-web", "--bind", bind, "--web-viewer-port", str(port), "--port", str(grpc)]
        url = f"http://{bind}:{port}/?url=" + quote(f"rerun+http://{bind}:{grpc}/proxy", safe="")
        click.echo(f"serving {rrd}: open {url}  (Ctrl-C stops)", err=True)
    import signal

    # `rerun` is a Python wrapper that runs the viewer binary as its child: both go in a process group of
    # their own, and the whole group goes when litmap is stopped, by Ctrl-C or by a kill
    proc = subprocess.Popen(args, stderr=subprocess.DEVNULL if web else None, start_new_session=True)

    def stop(*_: object) -> None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass

    signal.signal(signal.SIGTERM, stop)
    try:
        code = proc.wait()
    except KeyboardInterrupt:
        stop()
        code = proc.wait()
    stop()  # the viewer binary may outlive its wrapper
    raise SystemExit(max(code, 0))


RRD_MAGIC = b"RRF"  # every .rrd starts with it, then its format's version ("RRF2" for the installed Rerun)


def _head(path: Path, n: int) -> bytes:
    with open(path, "rb") as f:
        return f.read(n)


def _image_option(values: tuple[str, ...]) -> dict[str, Path]:
    images = {}
    for value in values:
        name, sep, path = value.partition("=")
        if not sep or not name or not path:
            raise click.BadParameter(f"expected CAMERA=IMAGE, got {value!r}", param_hint="--image")
        if name in images:
            raise click.BadParameter(f"camera {name} given twice", param_hint="--image")
        if not Path(path).is_file():
            raise click.BadParameter(f"{path}: {'is a folder' if Path(path).is_dir() else 'no such file'}",
                                     param_hint="--image")
        images[name] = Path(path)
    return images


@main.command()
@click.argument("scan", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--image", "images", multiple=True, required=True, metavar="CAMERA=IMAGE",
              help="A photo and the rig camera that took it; repeat for more cameras.")
@click.option("--rig", "rig_path", required=True, type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Rig file with each camera's K, D and T_cam_lidar.")
@click.option("-o", "--out", "out", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Coloured scan to write (.ply or .npz); overlay PNGs go beside it.")
@click.option("--force", is_flag=True, help="Replace an existing scan or overlay of that name (never an input).")
def colourise(scan: Path, images: tuple[str, ...], rig_path: Path, out: Path, force: bool) -> None:
    """Colour one scan (PCD, PLY, npz or KITTI .bin) with photos through the fusion stage, and draw the
    points over each photo (OUT.CAMERA.png) to check the calibration."""
    from calib.rig import load_rig
    from recorder.recording.output import check_output
    from replay.colourise import colourise_files, overlay_path

    photos = _image_option(images)
    inputs = [scan, rig_path, *photos.values()]
    check_output(out, inputs, force=force)
    for name in photos:
        check_output(overlay_path(out, name), inputs, force=force, option=f"-o (its {name} overlay)")
    rig = load_rig(rig_path)
    report = colourise_files(scan, photos, rig, out)
    s = report.stats
    click.echo(f"{out}: {s.coloured} of {s.points} points coloured ({100 * s.share('coloured'):.1f} %), "
               f"{s.occluded} occluded, {s.blind} outside every image")
    for name, count in s.per_camera.items():
        in_view = report.in_view.get(name, 0)
        share = 100 * count / in_view if in_view else 0.0
        click.echo(f"  {name}: {count} points coloured of {in_view} in its image ({share:.1f} %)")
    for png in report.overlays:
        click.echo(f"  overlay: {png}")


@main.command()
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=Path("out/demo"),
              show_default=True, help="Folder for the recordings, .rrd files and maps.")
@click.option("--quick", is_flag=True, help="Short recordings (3 s evaluations, a 4 s walk, 10 board photos a "
                                            "camera) instead of the paper's 25 s evaluations, a 10 s walk and 20 "
                                            "photos; the calibration recording is 20 s either way.")
@click.option("--profile", type=click.Choice(["field", "ideal"]), default="field", show_default=True,
              help="The simulator's profile.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--no-calib", is_flag=True, help="Replay with the simulator's true rig instead of calibrating one.")
def demo(out_dir: Path, quick: bool, profile: str, seed: int, no_calib: bool) -> None:
    """The paper's experiment on the simulated rig: the rig calibrated from the nominal one (boards, chart, a
    calib recording), then LIGHT and DARK evaluations and a walk, replayed with it and scored against the
    simulator's truth (calibration errors, map colour error, coloured share, ATE, real-time factor)."""
    from replay.demo import DemoPlan, run_demo

    report = run_demo(out_dir, DemoPlan.of(quick, profile, seed, calibrate=not no_calib),
                      echo=lambda line: click.echo(line, err=True))
    if report.calibration:
        click.echo(report.calibration_table())
    click.echo(report.table())
    click.echo(f"files in {out_dir} ({report.seconds:.0f} s); open one with `litmap view {out_dir}/light.rrd`")
    if quick:
        click.echo("the full experiment (25 s evaluations): litmap demo --out DIR")


@main.command()
@click.argument("which", type=click.Choice(["decode", "recording", "live", "fusion", "enhance", "replay", "calib",
                                                    "odometry", "all"]),
                default="all")
@click.option("--shared-data", type=click.Path(path_type=Path), default=None,
              help="Folder with the real recordings (default: ../shared/data next to the checkout).")
@click.option("--repeats", default=5, show_default=True, help="Runs per measurement; the best is kept.")
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON (with the load average).")
def bench(which: str, shared_data: Path | None, repeats: int, as_json: bool) -> None:
    """Throughput benchmarks against DESIGN.md's targets, each with its anchor run in the same process."""
    from dataclasses import asdict

    from replay.bench import BENCHES, SHARED_DATA, format_rows

    data = shared_data or SHARED_DATA
    if not data.exists():
        click.echo(f"litmap: note: {data} not found; benchmarking synthetic data only", err=True)
        data = None
    failed = False
    figures: dict[str, list[dict]] = {}
    for name, fn in BENCHES.items():
        if which in (name, "all"):
            rows = fn(data, repeats=repeats)
            if as_json:
                figures[name] = [asdict(r) for r in rows]
            else:
                click.echo(format_rows(f"== {name} ==", rows))
            failed |= any(r.ok is False for r in rows)
    if as_json:
        click.echo(json.dumps({"load_average": os.getloadavg(), "benches": figures}, indent=2))
    sys.exit(1 if failed else 0)



if __name__ == "__main__":
    main()
