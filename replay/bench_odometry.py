"""`litmap bench odometry`: the corridor odometry (LiDAR + cameras) against KISS-ICP alone, per scenario and light
level, on simulated walks scored against the simulator's truth, with the time per scan of each.

Scenarios (seed 1, the simulator's true rig standing in for a calibrated one):
- straight 480 lx: the walk's first 10 s, 8.3 m along the west corridor (ideal profile): target ATE ≤ 50 mm and
  drift ≤ 1 %, where KISS-ICP alone drifts;
- straight field 480 lx: the same on the field profile (rough walls, lamps, webcams with their own timing);
- straight 0.5 lx: the same in the dark (30 ms exposures: frames too blurred to colour, not to track);
- straight field 0.5 lx: the field profile's webcams in the dark, where tracks are too few and the odometry
  falls back to the LiDAR: no worse than KISS-ICP alone;
- crossing 480 lx: the first 20 s, through the crossing with a left turn: no worse than KISS-ICP alone.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from calib.rig import Rig
from mapping.degeneracy import Constraints
from mapping.evaluation import TrajectoryError, trajectory_error
from mapping.odometry import Odometry, OdometryConfig

from .bench import BenchRow

ATE_TARGET_M = 0.05
DRIFT_TARGET_PCT = 1.0


@dataclass
class OdometryRun:
    """One recording's trajectory, how each rotation's pose was found and the time it took."""

    times: list[float]
    poses: list[np.ndarray]
    sources: list[str] = field(default_factory=list)  # per rotation: "lidar" or "lidar+cameras"
    reasons: list[str] = field(default_factory=list)  # why the cameras did not step in ("" when they did)
    constraints: list[Constraints] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def ms_per_scan(self) -> float:
        return 1e3 * self.seconds / max(len(self.times), 1)

    def error(self, truth_mcap: Path) -> TrajectoryError:
        from recorder.sim.record import true_trajectory

        return trajectory_error(self.times, self.poses, *true_trajectory(truth_mcap))

    def share(self, source: str) -> float:
        return self.sources.count(source) / max(len(self.sources), 1)


def odometry_over(path: Path, rig: Rig | None, cameras: bool = True, end_s: float | None = None,
                  model: str | None = None) -> OdometryRun:
    """Replay only the odometry of a recording, as the pipeline drives it (frames decoded during the LiDAR's
    registration, then handed over); `cameras=False` is KISS-ICP alone with the same settings. The rig is
    the recording's own unless given."""
    from .streams import REPLAY_RESOLUTION, RESOLUTIONS, RecordingStreams

    streams = RecordingStreams(path, rig, model, end_s=end_s, frame_scale=RESOLUTIONS[REPLAY_RESOLUTION])
    odometry = Odometry(replace(OdometryConfig(), cameras=cameras), streams.rig.cameras)
    streams.grey_scale = odometry.grey_scale
    run = OdometryRun([], [])
    start = time.perf_counter()
    for rotation in streams.rotations(resolved=False):
        odometry.register(rotation.scan, (lambda r=rotation: r.resolve().motion_frames) if cameras else None)
        step = odometry.step
        run.sources.append(step.source)
        run.reasons.append(step.reason)
        run.constraints.append(step.constraints)
    run.seconds = time.perf_counter() - start
    run.times, run.poses = odometry.trajectory.times, odometry.trajectory.poses
    return run


SCENARIOS = {  # name: (lux, duration s, profile, the targets apply)
    "straight 480 lx": (480.0, 10.0, "ideal", True),
    "straight field 480 lx": (480.0, 10.0, "field", False),
    "straight 0.5 lx": (0.5, 10.0, "ideal", False),
    "straight field 0.5 lx": (0.5, 10.0, "field", False),
    "crossing 480 lx": (480.0, 20.0, "ideal", False),
}


def bench_odometry(shared_data: Path | None, repeats: int = 1, scenarios: tuple[str, ...] = tuple(SCENARIOS),
                   echo=print) -> list[BenchRow]:
    from recorder.sim import default_rig, simulate

    rows: list[BenchRow] = []
    with tempfile.TemporaryDirectory(prefix="litmap-bench-odometry-") as tmp:
        for name in scenarios:
            lux, duration, profile, targets = SCENARIOS[name]
            path = Path(tmp) / f"{name.replace(' ', '_')}.mcap"
            t0 = time.perf_counter()
            simulate(path, "walk", lux=lux, duration=duration, seed=1, profile=profile)
            echo(f"{name}: simulated {duration:.0f} s in {time.perf_counter() - t0:.0f} s")
            rig = default_rig(1, profile=profile).rig
            ours, kiss = odometry_over(path, rig, True), odometry_over(path, rig, False)
            e_ours, e_kiss = ours.error(path), kiss.error(path)
            echo(f"{name}: ours {e_ours.line()}; KISS-ICP {e_kiss.line()}")
            ate_ok = e_ours.ate_m <= ATE_TARGET_M if targets else e_ours.ate_m <= e_kiss.ate_m
            rows += [
                BenchRow(f"{name}: ATE, LiDAR + cameras", 1e3 * e_ours.ate_m, "mm",
                         f"≤ {ATE_TARGET_M * 1e3:.0f}" if targets else "≤ KISS-ICP's", ate_ok),
                BenchRow(f"{name}: ATE, KISS-ICP alone", 1e3 * e_kiss.ate_m, "mm"),
                BenchRow(f"{name}: drift, LiDAR + cameras", e_ours.drift_pct, "%",
                         f"≤ {DRIFT_TARGET_PCT:.0f}" if targets else "",
                         e_ours.drift_pct <= DRIFT_TARGET_PCT if targets else None),
                BenchRow(f"{name}: drift, KISS-ICP alone", e_kiss.drift_pct, "%"),
                BenchRow(f"{name}: rotations the cameras helped", 100 * ours.share("lidar+cameras"), "%"),
                BenchRow(f"{name}: time per scan, LiDAR + cameras", ours.ms_per_scan, "ms", "≤ 100 (10 Hz)",
                         ours.ms_per_scan <= 100.0),
                BenchRow(f"{name}: time per scan, KISS-ICP alone", kiss.ms_per_scan, "ms"),
            ]
    return rows
