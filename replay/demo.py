"""`litmap demo`: the paper's experiment end to end on the simulated rig, scored against the simulator's truth.

First the rig is calibrated as a user would, starting from the hand-measured nominal rig the simulator
writes: checkerboard photos (`calib intrinsics`) and a colour chart (`calib colour`) per camera, then a
`calib` recording (`calib extrinsic`, every camera at once); each camera's result is scored against the
true rig. The recordings are the field profile's (lamps, webcams, LiDAR dropouts): the two evaluation
recordings at 480 lx (LIGHT) and 0.5 lx (DARK) and a walk along the corridor. Each is replayed with the
calibrated rig (`replay_recording`), DARK twice (enhancement off and on); the maps are scored against
`Scene.true_colour` (median CIEDE2000 of the coloured voxels), the walk's trajectory against the true one
(ATE), and every replay's real-time factor is kept. `--quick` makes every recording a few seconds long.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calib.rig import Rig, save_rig


@dataclass(frozen=True)
class DemoPlan:
    eval_s: float
    walk_s: float
    profile: str = "field"
    seed: int = 0
    calib_s: float = 20.0  # the `calib` recording, s (0: replay with the simulator's true rig, no calibration)
    boards: int = 20  # checkerboard photos per camera

    @classmethod
    def of(cls, quick: bool, profile: str = "field", seed: int = 0, calibrate: bool = True) -> DemoPlan:
        calib_s = 20.0 if calibrate else 0.0  # six holds: with three (8 s) SfM over 12 images varies run to run
        if quick:
            return cls(3.0, 4.0, profile, seed, calib_s, 10)
        return cls(25.0, 10.0, profile, seed, calib_s, 20)


@dataclass
class CalibrationRow:
    camera: str
    nominal_mm: float  # the nominal rig's T_cam_lidar from the truth
    nominal_deg: float
    mm: float | None  # the calibrated one's (None: extrinsic calibration refused)
    deg: float | None
    focal_pct: float  # intrinsics: the larger of |fx|, |fy| error, % of the truth
    principal_px: float  # intrinsics: principal point error, px
    delta_e_before: float  # colour: median CIEDE2000 of the chart's patches to the reference, before / after
    delta_e_after: float


@dataclass
class DemoRow:
    name: str
    recording_s: float
    coloured_pct: float
    delta_e: float | None  # median CIEDE2000 of the map's coloured voxels against the truth
    ate_m: float | None
    realtime: float
    frames_enhanced: int
    rrd_mb_per_min: float


@dataclass
class DemoReport:
    rig: str
    rows: list[DemoRow] = field(default_factory=list)
    seconds: float = 0.0
    calibration: list[CalibrationRow] = field(default_factory=list)
    calibration_s: float = 0.0

    def calibration_table(self) -> str:
        lines = ["| camera | nominal rig | calibrated | focal length | principal point | chart ΔE00 before → after |",
                 "|---|---|---|---|---|---|"]
        for c in self.calibration:
            done = "refused" if c.mm is None else f"{c.mm:.1f} mm / {c.deg:.3f}°"
            lines.append(f"| {c.camera} | {c.nominal_mm:.1f} mm / {c.nominal_deg:.2f}° | {done} | "
                         f"{c.focal_pct:.2f} % | {c.principal_px:.2f} px | {c.delta_e_before:.2f} → "
                         f"{c.delta_e_after:.2f} |")
        took = f"calibration took {self.calibration_s:.0f} s"
        return "\n".join(lines) + f"\n(errors from the simulator's true rig; {took})"

    def table(self) -> str:
        head = ("| run | recording | coloured | map ΔE00 (median) | ATE | real time | frames enhanced | .rrd MB/min |\n"
                "|---|---|---|---|---|---|---|---|")
        lines = [head]
        for r in self.rows:
            de = f"{r.delta_e:.2f}" if r.delta_e is not None else "—"
            ate = f"{1000 * r.ate_m:.0f} mm" if r.ate_m is not None else "—"
            lines.append(f"| {r.name} | {r.recording_s:.1f} s | {r.coloured_pct:.1f} % | {de} | {ate} | "
                         f"{r.realtime:.2f}× | {r.frames_enhanced} | {r.rrd_mb_per_min:.1f} |")
        return "\n".join(lines) + f"\nrig: {self.rig}"


def map_error(mcap: Path, ply: Path, traj: Path) -> float:
    """Median CIEDE2000 of a replay's exported map (PLY) against the simulator's truth of `mcap`."""
    import open3d as o3d

    from recorder.sim.scoring import map_colour_error
    from replay.export import read_tum

    cloud = o3d.t.io.read_point_cloud(str(ply))
    xyz = cloud.point["positions"].numpy().astype(np.float64)
    rgb = cloud.point["colors"].numpy()
    times, _ = read_tum(traj)
    err = map_colour_error(mcap, xyz, rgb, float(times[0]))
    return float(np.median(err)) if len(err) else float("nan")


def _walk_ate(mcap: Path, traj: Path) -> float:
    from mapping.evaluation import trajectory_error
    from recorder.sim.record import true_trajectory
    from replay.export import read_tum

    return trajectory_error(*read_tum(traj), *true_trajectory(mcap)).ate_m


def _calib_command(*args: object) -> dict:
    """`litmap calib ARGS --json` in this process: its summary (a refusal raises its one-line error)."""
    from replay.calib_commands import calib

    said = io.StringIO()
    with contextlib.redirect_stdout(said):
        calib.main([str(a) for a in args] + ["--json"], standalone_mode=False)
    return json.loads(said.getvalue())


def _calibrate(out: Path, plan: DemoPlan, report: DemoReport, echo: Callable[[str], None]) -> Rig:
    """The rig calibrated from simulated captures as a user would calibrate theirs (module docstring); the
    per-camera errors from the truth go into `report`."""
    from calib.camera import transform_error
    from calib.rig import load_rig
    from recorder.sim import default_rig, simulate_boards, simulate_chart
    from recorder.sim.captures import BOARD_SQUARE_M, BOARD_SQUARES
    from recorder.sim.record import simulate

    start = time.perf_counter()
    truth = default_rig(plan.seed, profile=plan.profile)
    echo(f"simulating the calibration recording: calib, {plan.calib_s:g} s ({plan.profile} profile)")
    capture = simulate(out / "calib.mcap", "calib", duration=plan.calib_s, seed=plan.seed, profile=plan.profile)
    rig_path = out / "rig.yaml"
    shutil.copyfile(capture.rig_yaml, rig_path)  # the hand-measured nominal rig: where a user starts
    nominal = load_rig(rig_path)
    charts: dict[str, dict] = {}
    for index, cam in enumerate(truth.cameras):
        boards, chart = out / "captures" / f"boards_{cam.name}", out / "captures" / f"chart_{cam.name}"
        echo(f"calibrating {cam.name}: intrinsics from {plan.boards} board photos, colour from a chart")
        simulate_boards(cam, boards, count=plan.boards, seed=plan.seed, index=index)
        _calib_command("intrinsics", "--camera", cam.name, boards, "--board", "x".join(map(str, BOARD_SQUARES)),
                       "--square", BOARD_SQUARE_M, "--rig", rig_path)
        simulate_chart(cam, chart, seed=plan.seed, index=index)
        charts[cam.name] = _calib_command("colour", "--camera", cam.name, chart, "--rig", rig_path)
    echo("calibrating the extrinsics of every camera from the calib recording")
    refused = None
    try:
        _calib_command("extrinsic", capture.mcap, "--rig", rig_path, "--keep-intrinsics")
    except ValueError as err:
        refused = str(err)
        echo(f"  extrinsic calibration refused: {refused}; the replays use the nominal extrinsics")
    calibrated = load_rig(rig_path)
    for cam in calibrated.cameras:
        true_cam = truth.rig.camera(cam.name)
        m0, d0 = transform_error(nominal.camera(cam.name).T_cam_lidar, true_cam.T_cam_lidar)
        m, d = transform_error(cam.T_cam_lidar, true_cam.T_cam_lidar)
        k, kt = cam.K, true_cam.K
        report.calibration.append(CalibrationRow(
            cam.name, 1000 * m0, d0, None if refused else 1000 * m, None if refused else d,
            100 * max(abs(k[0, 0] / kt[0, 0] - 1), abs(k[1, 1] / kt[1, 1] - 1)),
            float(np.hypot(k[0, 2] - kt[0, 2], k[1, 2] - kt[1, 2])),
            charts[cam.name]["delta_e_before_median"], charts[cam.name]["delta_e_after_median"]))
    report.calibration_s = time.perf_counter() - start
    report.rig = f"calibrated from the nominal rig ({rig_path}{'; extrinsics refused' if refused else ''})"
    return calibrated


def run_demo(out: Path, plan: DemoPlan, echo: Callable[[str], None] = print) -> DemoReport:
    from recorder.sim import default_rig
    from recorder.sim.record import simulate
    from replay.run import replay_recording

    start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    report = DemoReport(rig="")
    if plan.calib_s > 0:
        rig = _calibrate(out, plan, report, echo)
    else:
        rig = default_rig(plan.seed, profile=plan.profile).rig
        rig_path = save_rig(rig, out / "rig.yaml")
        report.rig = f"the simulator's true rig ({rig_path})"
    recordings = {
        "light": ("eval", 480.0, plan.eval_s),
        "dark": ("eval", 0.5, plan.eval_s),
        "walk": ("walk", 480.0, plan.walk_s),
    }
    made: dict[str, Path] = {}
    for name, (scenario, lux, duration) in recordings.items():
        echo(f"simulating {name}: {scenario} at {lux:g} lx, {duration:g} s ({plan.profile} profile)")
        res = simulate(out / f"{name}.mcap", scenario, lux=lux, duration=duration, seed=plan.seed,
                       profile=plan.profile)
        made[name] = res.mcap
    runs = (("LIGHT 480 lx", "light", "auto"), ("DARK 0.5 lx, raw", "dark", "off"),
            ("DARK 0.5 lx, enhanced", "dark", "on"), ("walk 480 lx", "walk", "auto"))
    for label, name, enhance in runs:
        stem = f"{name}_{enhance}" if name == "dark" else name
        rrd, ply, traj = out / f"{stem}.rrd", out / f"map_{stem}.ply", out / f"trajectory_{stem}.txt"
        for path in (rrd, ply, traj):
            path.unlink(missing_ok=True)
        echo(f"replaying {label}")
        summary = replay_recording([made[name]], rrd, rig=rig, enhance=enhance, exports=[ply, traj])
        for warning in summary.warnings:
            echo(f"  warning: {warning}")
        walk = name == "walk"
        report.rows.append(DemoRow(
            label, summary.recording_s, 100.0 * summary.coloured / max(summary.points, 1),
            None if walk else map_error(made[name], ply, traj), _walk_ate(made[name], traj) if walk else None,
            summary.realtime, summary.frames_enhanced, summary.rrd_mb_per_min))
    report.seconds = time.perf_counter() - start
    return report
