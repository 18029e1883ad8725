"""`litmap record`, `litmap recover` and `litmap replay-udp`.

Only click is imported at module level; each command imports the recorder when it runs, so `--help`
stays instant and never touches the processing stack.
"""

from __future__ import annotations

import math
import sys
from datetime import datetime, timezone
from pathlib import Path

import click

from recorder.cli_types import PORT, SECONDS, Address, Number


@click.command("record")
@click.option("--rig", "rig_path", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Rig file (rig.yaml): LiDAR ports and cameras.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder for rec_0000.mcap, rec_0001.mcap, ... (numbering continues after existing files).")
@click.option("--duration", type=SECONDS, default=None, help="Stop after this many seconds (default: until Ctrl-C).")
@click.option("--split-size", type=Number(0, low_open=True, unit=" of MB"), default=None,
              help="Start a new file after this many MB.")
@click.option("--split-duration", type=SECONDS, default=None, help="Start a new file after this many seconds.")
@click.option("--bind", type=Address(), default=None,
              help="Local address to receive on (default: the rig's lidar.bind_address).")
@click.option("--data-port", type=PORT, default=None, help="Velodyne data port (default: rig, usually 2368).")
@click.option("--position-port", type=PORT, default=None, help="Position packet port (default: rig, usually 8308).")
@click.option("--sensor-ip", type=Address(), default=None,
              help="Accept packets only from this address (others are counted and reported).")
@click.option("--min-free", type=Number(0, unit=" of MB"), default=500.0, show_default=True,
              help="Stop cleanly when the output disk has less than this many MB free.")
@click.option("--status-every", type=SECONDS, default=None,
              help="Seconds between status lines (default: 1 on a terminal, 5 otherwise).")
@click.option("--live-view", is_flag=True,
              help="Serve a live view (Rerun's web viewer) of the latest rotation, thumbnails and health plots, "
                   "from a separate process that the recording never waits for.")
@click.option("--live-port", type=click.IntRange(1, 65534), default=9090, show_default=True,
              help="TCP port of the live view's web page; its gRPC data stream uses the next port.")
@click.option("--live-bind", type=Address(), default="127.0.0.1", show_default=True,
              help="Address the live view listens on (0.0.0.0: every interface, e.g. the rig's Wi-Fi).")
@click.pass_context
def record(ctx: click.Context, rig_path: Path, out_dir: Path, duration: float | None, split_size: float | None,
           split_duration: float | None, bind: str | None, data_port: int | None, position_port: int | None,
           sensor_ip: str | None, min_free: float, status_every: float | None, live_view: bool, live_port: int,
           live_bind: str) -> None:
    """Record Velodyne UDP packets and every camera of the rig into MCAP files, losing nothing.

    SIGINT / SIGTERM stop cleanly and finalise the file; a failing camera is reported and retried while
    everything else keeps recording.
    """
    from calib.rig import load_rig
    from recorder.liveview.feed import LiveViewOptions
    from recorder.record.cameras import check_sources
    from recorder.record.session import Recorder, RecordOptions

    if not live_view:
        for name in ("live_port", "live_bind"):
            if ctx.get_parameter_source(name) is not click.core.ParameterSource.DEFAULT:
                raise click.UsageError(f"--{name.replace('_', '-')} needs --live-view")
    rig = load_rig(rig_path)
    check_sources(rig, str(rig_path))
    opts = RecordOptions(out_dir, duration, split_size, split_duration, bind, data_port, position_port, sensor_ip,
                         min_free, status_every, keep_signal_handlers=True,
                         live_view=LiveViewOptions(live_bind, live_port) if live_view else None)
    tty = sys.stderr.isatty()

    def console(line: str) -> None:
        if line.startswith("\r"):  # the status line, redrawn in place on a terminal
            click.echo(line + "\x1b[K", err=True, nl=False)
        else:
            click.echo(("\r\x1b[K" if tty else "") + line, err=True)

    result = Recorder(rig, rig_path.read_text(), opts, console).run()
    if tty:
        click.echo("", err=True)
    images = ", ".join(f"{n} {cam}" for cam, n in sorted(result.images.items())) or "no"
    click.echo(f"{len(result.files)} file(s): {', '.join(result.files)}")
    click.echo(f"{result.packets} data packets, {result.position_packets} position packets, {images} frames; "
               f"lost: {result.kernel_drops} in the kernel, {result.lost_by_gaps} by sequence gaps"
               f" ({result.stop_reason or 'stopped'})")
    stored = f" ({result.invalid_stored} kept on /velodyne_packets_invalid)" if result.invalid else ""
    click.echo(f"ignored: {result.foreign} from other addresses, {result.wrong_size} of the wrong size, "
               f"{result.invalid} invalid{stored}")
    if result.foreign:
        click.echo(f"litmap: warning: {result.foreign_message}", err=True)
    if result.invalid:
        click.echo(f"litmap: warning: {result.invalid} packet(s) no Velodyne sends were not counted as data"
                   f"{stored}", err=True)
    for cam, events in result.camera_failures.items():
        click.echo(f"camera {cam}: {len(events)} problem(s), last: {events[-1]}")
    if result.live_view:
        click.echo(f"live view: {result.live_view}")
    if result.problems:  # already printed, once, when it happened (`litmap: error: …`)
        sys.exit(2)


def _ns(t: int | None) -> str:
    if t is None:
        return "-"
    return datetime.fromtimestamp(t / 1e9, tz=timezone.utc).isoformat(timespec="milliseconds")


@click.command("recover")
@click.argument("broken", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("-o", "--out", "out", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Finalised recording to write.")
@click.option("--force", is_flag=True, help="Replace an existing output (never the input).")
@click.option("--salvage-suspect", is_flag=True,
              help="Copy the messages of chunks that fail their CRC too (their content is suspect; the new "
                   "file's litmap_recover metadata says so).")
def recover(broken: Path, out: Path, force: bool, salvage_suspect: bool) -> None:
    """Salvage every readable message of a recording cut by a crash or power loss, or damaged, into a
    finalised file; damaged chunks are reported and, unless --salvage-suspect, left out."""
    from recorder.recording import RecordingReader, recover_recording
    from recorder.recording.output import check_output, replacing

    check_output(out, [broken], force=force)
    with replacing(out) as partial:
        result = recover_recording(broken, partial, salvage_suspect=salvage_suspect)
    with RecordingReader(out) as reader:
        summary = reader.summary()
    size = broken.stat().st_size
    for problem in result.problems:
        click.echo(f"litmap: warning: {problem}", err=True)
    if result.truncated:
        click.echo(f"{broken}: cut short: {result.problem}")
    if result.damaged:
        skipped = sum(1 for d in result.chunk_damage if d.salvaged < 0)
        click.echo(f"{broken}: damaged: {len(result.chunk_damage)} chunk(s) failed their CRC or did not decompress "
                   f"({skipped} left out, {result.suspect_messages} suspect message(s) salvaged); "
                   f"{len(result.problems)} problem(s) reported above")
    if not result.truncated and not result.damaged:
        click.echo(f"{broken}: was finalised and every chunk passed its CRC; nothing was lost")
    click.echo(f"{out}: {result.messages} messages recovered, {_ns(summary.start_ns)} to {_ns(summary.end_ns)}"
               + (f" ({(summary.end_ns - summary.start_ns) / 1e9:.3f} s)" if summary.start_ns is not None else ""))
    width = max((len(t) for t in summary.topics), default=0)
    for topic, t in sorted(summary.topics.items()):
        click.echo(f"  {topic:<{width}}  {t.message_count:>8}  last at {_ns(t.last_log_time_ns)}")
    if result.truncated:
        click.echo(f"lost: whatever was written after the last complete message (the file ends at byte {size}; "
                   f"recovered data ends at {_ns(summary.end_ns)})")


def _rate(value: str) -> float | None:
    if value.lower() == "max":
        return None
    try:
        rate = float(value)
    except ValueError:
        raise click.BadParameter(f"expected a number or 'max', got {value!r}", param_hint="--rate") from None
    if not math.isfinite(rate) or rate <= 0:
        raise click.BadParameter(f"must be a positive number or 'max', got {value}", param_hint="--rate")
    return rate


@click.command("replay-udp")
@click.argument("source", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--port", type=PORT, default=2368, show_default=True, help="UDP port for data packets.")
@click.option("--position-port", type=PORT, default=8308, show_default=True, help="UDP port for position packets.")
@click.option("--host", default="127.0.0.1", show_default=True, help="The only host packets are sent to.")
@click.option("--rate", default="1.0", show_default=True,
              help="Speed factor of the recorded timing, or 'max' for as fast as possible.")
def replay_udp(source: Path, port: int, position_port: int, host: str, rate: str) -> None:
    """Send the Velodyne packets of a pcap/pcapng capture or litmap recording over UDP with their
    original timing, like VeloView's packet player."""
    import socket

    from recorder.record.player import play

    rate_ = _rate(rate)
    try:
        socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as err:
        raise click.BadParameter(f"cannot send to {host!r}: {getattr(err, 'strerror', None) or err}",
                                 param_hint="--host") from None
    result = play(source, host=host, port=port, position_port=position_port, rate=rate_)
    for problem in result.problems or []:
        click.echo(f"litmap: warning: {problem}", err=True)
    click.echo(f"sent {result.data_packets} data packets to {host}:{port} and {result.position_packets} "
               f"position packets to {host}:{position_port} in {result.seconds:.2f} s "
               f"(recorded span {result.span_s:.2f} s)")
