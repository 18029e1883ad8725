"""`litmap sim`: simulated recordings and calibration captures from the command line.

    litmap sim OUT.mcap --scenario eval|calib|walk [--profile ideal|field] [--lux 480] [--duration S] [--seed N]
               [--lidar ...] [--dual] [--cameras none|NAME,…] [--tunnel …] [--mains-hz …]
    litmap sim --live --port 2368 [--host 127.0.0.1] [--scenario ...] [--duration S] [--seed N] [--lidar ...] [--dual]
    litmap sim boards --camera NAME OUT_DIR [--profile field]
    litmap sim chart --camera NAME OUT_DIR [--profile field]
"""

from __future__ import annotations

from pathlib import Path

import click

from recorder.cli_types import PORT, SECONDS, Number

from .profile import PROFILES, TUNNELS
from .rig import CAMERA_NAMES, CameraTruth, default_rig
from .trajectory import SCENARIOS


class _RecordByDefault(click.Group):
    """A group whose first argument is either a subcommand or the recording to write; `--live` anywhere
    selects live mode."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if "--live" in args:
            rest = [a for a in args if a != "--live"]
            args = rest if rest[:1] == ["live"] else ["live", *rest]
        return super().parse_args(ctx, args)

    def resolve_command(self, ctx: click.Context, args: list[str]):
        if args and args[0] not in self.commands:
            return "record", self.commands["record"], args
        return super().resolve_command(ctx, args)


@click.group("sim", cls=_RecordByDefault)
def sim() -> None:
    """Simulated rig: recordings (OUT.mcap), live UDP packets (--live) and calibration captures (boards, chart)."""


LUX = Number(0, low_open=True, unit=" of lux")


def _cameras(value: str | None) -> tuple[str, ...] | None:
    """`--cameras`: none (a LiDAR-only recording), or camera names separated by commas (default: all)."""
    if value is None:
        return None
    if value.strip().lower() in ("none", ""):
        return ()
    names = tuple(n.strip() for n in value.split(",") if n.strip())
    bad = [n for n in names if n not in CAMERA_NAMES]
    if bad:
        raise click.BadParameter(f"unknown camera {bad[0]!r}; cameras: {', '.join(CAMERA_NAMES)} or none",
                                 param_hint="--cameras")
    return names


@sim.command("record")
@click.argument("out", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--scenario", type=click.Choice(SCENARIOS), default="eval", show_default=True)
@click.option("--profile", type=click.Choice(list(PROFILES)), default="ideal", show_default=True,
              help="ideal: uniform light, perfect sensors; field: lamps, webcams, LiDAR dropouts, rough tunnel")
@click.option("--lux", type=LUX, default=480.0, show_default=True,
              help="illuminance (0.5 = DARK, 480 = LIGHT); field: at the reference point, the crossing's floor")
@click.option("--duration", type=SECONDS, default=None, help="seconds (default: eval 25, calib 20, walk 30)")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--lidar", type=click.Choice(["puck-hires", "vlp16"]), default="puck-hires", show_default=True)
@click.option("--dual", is_flag=True, help="dual-return packets")
@click.option("--workers", type=click.IntRange(1, 64), default=2, show_default=True, help="camera worker processes")
@click.option("--cameras", "camera_names", default=None,
              help="none (LiDAR only) or camera names separated by commas  [default: all four]")
@click.option("--tunnel", type=click.Choice(TUNNELS), default=None,
              help="field profile: the tunnel's cross-section  [default: arch]")
@click.option("--mains-hz", type=click.Choice(["0", "50", "60"]), default=None,
              help="field profile: mains frequency the fixtures flicker at twice of; 0: steady  [default: 50]")
@click.option("--clock-offset", type=float, default=None,
              help="seconds the LiDAR's own clock reads ahead of the host's  [default: ideal 0, field 0.35]")
@click.option("--clock-drift", type=float, default=None,
              help="ppm the LiDAR's clock runs fast against the host's  [default: ideal 0, field 20]")
@click.option("--receive-jitter", type=float, default=None,
              help="mean queueing delay of host receive stamps, seconds (exponential)  [default: ideal 25e-6, "
                   "field 60e-6]")
@click.option("--force", is_flag=True, help="Replace an existing recording of that name.")
def record(out: Path, scenario: str, profile: str, lux: float, duration: float | None, seed: int, lidar: str,
           dual: bool, workers: int, camera_names: str | None, tunnel: str | None, mains_hz: str | None,
           clock_offset: float | None, clock_drift: float | None, receive_jitter: float | None, force: bool) -> None:
    """Write a simulated recording, its ground truth and a nominal rig file."""
    import math

    from tqdm import tqdm

    from .profile import with_changes
    from .record import LidarClock, simulate
    from .rig import LidarTruth

    prof = PROFILES[profile]
    if (tunnel is not None or mains_hz is not None) and not prof.light.lamps:
        raise click.BadParameter("only the field profile has a tunnel shape and lamps",
                                 param_hint="--tunnel/--mains-hz")
    if tunnel is not None:
        prof = with_changes(prof, scene={"tunnel": tunnel})
    if mains_hz is not None:
        prof = with_changes(prof, light={"mains_hz": float(mains_hz)})
    ls, base = prof.lidar, LidarTruth()
    defaults = (ls.clock_offset_s, ls.clock_drift_ppm, ls.receive_jitter_s) if ls.field else \
        (base.clock_offset_s, base.clock_drift_ppm, base.receive_jitter_s)
    given = (clock_offset, clock_drift, receive_jitter)
    clock_offset, clock_drift, receive_jitter = (d if v is None else v for v, d in zip(given, defaults))
    for name, value in (("--clock-offset", clock_offset), ("--clock-drift", clock_drift),
                        ("--receive-jitter", receive_jitter)):
        if not math.isfinite(value):
            raise click.BadParameter(f"must be a finite number, got {value}", param_hint=name)
    if receive_jitter < 0 or abs(clock_drift) > 1000 or abs(clock_offset) > 3600:
        raise click.BadParameter("jitter must be ≥ 0, |drift| ≤ 1000 ppm, |offset| ≤ 3600 s",
                                 param_hint="--clock-offset/--clock-drift/--receive-jitter")
    clock = LidarClock(clock_offset, clock_drift, receive_jitter) if any(v is not None for v in given) else None
    cameras = _cameras(camera_names)

    from recorder.recording.output import check_output

    check_output(out, [], force=force)
    with tqdm(total=100, unit="%", desc=f"sim {scenario}", leave=False) as bar:
        def progress(done: float, total: float) -> None:
            bar.n = round(100 * done / total)
            bar.refresh()

        res = simulate(out, scenario, lux=lux, duration=duration, seed=seed, lidar=lidar, dual=dual,
                       progress=progress, workers=workers, cameras=cameras, clock=clock, profile=prof)
    frames = sum(res.frames.values())
    bright = ", ".join(f"{k} {v:.3f}" for k, v in res.mean_brightness.items())
    click.echo(f"{res.mcap}: {res.rotations} rotations ({res.packets} packets), {frames} frames "
               f"in {res.seconds:.1f} s; mean brightness {bright}")
    click.echo(f"truth: {res.truth_yaml}, {res.truth_npz}; nominal rig: {res.rig_yaml}")


@sim.command("live")
@click.option("--port", type=PORT, default=2368, show_default=True, help="UDP data port")
@click.option("--host", default="127.0.0.1", show_default=True, help="the only address packets are sent to")
@click.option("--scenario", type=click.Choice(SCENARIOS), default="eval", show_default=True)
@click.option("--duration", type=SECONDS, default=None, help="seconds (default: eval 25, calib 20, walk 30)")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--lidar", type=click.Choice(["puck-hires", "vlp16"]), default="puck-hires", show_default=True)
@click.option("--dual", is_flag=True, help="dual-return packets")
@click.option("--profile", type=click.Choice(list(PROFILES)), default="ideal", show_default=True)
def live(port: int, host: str, scenario: str, duration: float | None, seed: int, lidar: str, dual: bool,
         profile: str) -> None:
    """Send the simulated LiDAR's packets over UDP at the real rate (the bytes `litmap sim OUT.mcap` writes
    for the same options). The recorder records its rig's cameras meanwhile (`testpattern:NAME` sources for a
    test pattern)."""
    from .live import send_live

    try:
        res = send_live(host, port, scenario, duration, seed, lidar, dual, profile=profile)
    except ValueError as err:
        raise click.BadParameter(str(err), param_hint="--host") from None
    except KeyboardInterrupt:
        raise click.exceptions.Exit(130) from None
    click.echo(f"sent {res.packets} packets to {res.host}:{res.port} in {res.seconds:.2f} s ({res.rate:.1f}/s)")


def _camera_option():
    return click.option("--camera", type=click.Choice(CAMERA_NAMES), required=True)


def _capture_profile_option():
    return click.option("--profile", type=click.Choice(list(PROFILES)), default="ideal", show_default=True,
                        help="field: the images come through the webcam's whole chain (ISP, JPEG)")


def _capture_camera(camera: str, seed: int, profile: str) -> tuple[CameraTruth, int]:
    """(the camera's truth, its index in the rig) for a capture."""
    rig = default_rig(seed, profile=profile)
    return rig.camera(camera), [c.name for c in rig.cameras].index(camera)


@sim.command("boards")
@_camera_option()
@click.argument("out_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--count", type=click.IntRange(1, 1000), default=20, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--lux", type=LUX, default=480.0, show_default=True)
@_capture_profile_option()
def boards(camera: str, out_dir: Path, count: int, seed: int, lux: float, profile: str) -> None:
    """Checkerboard images (10×7 squares, 40 mm) at varied poses, with the true corners."""
    from .captures import simulate_boards

    truth, index = _capture_camera(camera, seed, profile)
    path = simulate_boards(truth, out_dir, count=count, seed=seed, lux=lux, index=index)
    click.echo(f"{count} board images of {camera} in {out_dir}; truth {path}")


@sim.command("chart")
@_camera_option()
@click.argument("out_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--count", type=click.IntRange(1, 1000), default=3, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--lux", type=LUX, default=480.0, show_default=True)
@_capture_profile_option()
def chart(camera: str, out_dir: Path, count: int, seed: int, lux: float, profile: str) -> None:
    """24-patch colour chart images under one light, with patch pixels and reference values."""
    from .captures import simulate_chart

    truth, index = _capture_camera(camera, seed, profile)
    path = simulate_chart(truth, out_dir, count=count, seed=seed, lux=lux, index=index)
    click.echo(f"{count} chart images of {camera} in {out_dir}; truth {path}")
