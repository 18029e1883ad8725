"""`litmap demo`: the paper's experiment end to end on the simulated rig, scored against the simulator's truth.

The recordings are the field profile's (lamps, webcams, LiDAR dropouts): the two evaluation recordings at
480 lx (LIGHT) and 0.5 lx (DARK) and a walk along the corridor. Each is replayed as a user would
(`replay_recording`), DARK twice (enhancement off and on); the maps are scored against `Scene.true_colour`
(median CIEDE2000 of the coloured voxels), the walk's trajectory against the true one (ATE), and every
replay's real-time factor is kept. `--quick` makes every recording a few seconds long.
"""

from __future__ import annotations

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

    @classmethod
    def of(cls, quick: bool, profile: str = "field", seed: int = 0) -> DemoPlan:
        return cls(3.0, 4.0, profile, seed) if quick else cls(25.0, 10.0, profile, seed)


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


def _map_error(mcap: Path, ply: Path, traj: Path) -> float:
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


def run_demo(out: Path, plan: DemoPlan, echo: Callable[[str], None] = print) -> DemoReport:
    from recorder.sim import default_rig
    from recorder.sim.record import simulate
    from replay.run import replay_recording

    start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    rig: Rig = default_rig(plan.seed, profile=plan.profile).rig
    rig_path = out / "rig.yaml"
    save_rig(rig, rig_path)
    report = DemoReport(rig=f"the simulator's true rig ({rig_path})")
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
            None if walk else _map_error(made[name], ply, traj), _walk_ate(made[name], traj) if walk else None,
            summary.realtime, summary.frames_enhanced, summary.rrd_mb_per_min))
    report.seconds = time.perf_counter() - start
    return report
