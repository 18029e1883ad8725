"""`litmap bench calib`: the calibration figures DESIGN.md's targets name, each command run as a user runs it.

- extrinsic: a 20 s `calib` capture on the simulator's field profile (four cameras), calibrated from the
  nominal rig and from one with every camera perturbed by 5° / 10 cm; each camera's error from the truth
  against ≤ 10 mm / 0.2° (the paper: 2.91 mm / 0.31°);
- refine: the real PJLab street frames from their published T perturbed by 1° / 5 cm, against ≤ 0.3° / 3 cm;
- intrinsics on OpenCV's samples and on simulated boards, colour on a simulated chart, coverage of the
  simulated rig against the paper's 1.31 m, and the run time of every command.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from .bench import BenchRow

ROOT = Path(__file__).resolve().parents[1]
EXTRINSIC_TARGET = (10.0, 0.2)  # mm, degrees
REFINE_TARGET = (30.0, 0.3)
PAPER = "paper 2.91 mm / 0.31°"


def _litmap(*args: object) -> tuple[dict, float]:
    """Run `litmap ARGS --json` in a fresh process; (its summary, seconds)."""
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "replay.cli", *map(str, args), "--json"], capture_output=True,
                          text=True, cwd=ROOT)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        said = [line for line in done.stderr.splitlines() if line.startswith("litmap: ")]
        return {"error": said[0] if said else (done.stderr.strip().splitlines() or ["failed"])[-1]}, seconds
    return json.loads(done.stdout), seconds


def perturbed(t: np.ndarray, deg: float, metres: float, rng: np.random.Generator) -> np.ndarray:
    """T moved by exactly `deg` about a random axis and `metres` along a random direction (in T's frame)."""
    from calib.camera import rotation

    axis, shift = rng.normal(size=3), rng.normal(size=3)
    move = np.eye(4)
    move[:3, :3] = rotation(np.radians(deg) * axis / np.linalg.norm(axis))
    move[:3, 3] = metres * shift / np.linalg.norm(shift)
    return move @ t


PJLAB = {"ours_2": "calib.jpg", "ours_3": "calib.png"}


def pjlab_rig(folder: Path, t_cam_lidar: np.ndarray | None = None) -> tuple[dict, np.ndarray]:
    """A one-camera rig (as a dict) from a PJLab frame's `calib.txt` (K, D, T row-major), with `t_cam_lidar` in
    place of the published T when given; and the published T."""
    import cv2

    fields = dict(line.split(":", 1) for line in (folder / "calib.txt").read_text().strip().splitlines())
    t = np.vstack([np.array(fields["T"].split(), float).reshape(3, 4), [0, 0, 0, 1]])
    h, w = cv2.imread(str(folder / PJLAB[folder.name])).shape[:2]
    rig = {"lidar": {"model": "HDL-32E"}, "cameras": [
        {"name": "front", "width": w, "height": h, "fps": 10,
         "K": np.array(fields["K"].split(), float).reshape(3, 3).tolist(),
         "D": [float(v) for v in fields["D"].split()], "T_cam_lidar": (t if t_cam_lidar is None else t_cam_lidar)
         .tolist()}]}
    return rig, t


def _extrinsic_rows(tmp: Path) -> list[BenchRow]:
    import yaml

    from calib.camera import transform_error
    from calib.rig import load_rig, rig_from_dict, save_rig
    from recorder.sim import simulate

    start = time.perf_counter()
    sim = simulate(tmp / "calib.mcap", "calib", duration=20.0, seed=2, profile="field")
    rows = [BenchRow("field calib capture 20 s: generation", time.perf_counter() - start, "s")]
    truth = rig_from_dict(yaml.safe_load(sim.truth_yaml.read_text())["rig"])
    nominal = load_rig(sim.rig_yaml)
    rng = np.random.default_rng(5)
    moved = replace(nominal, cameras=tuple(replace(c, T_cam_lidar=perturbed(c.T_cam_lidar, 5.0, 0.10, rng))
                                           for c in nominal.cameras))
    starts = {"nominal": (sim.rig_yaml, tmp / "from-nominal.yaml"),
              "5°/10 cm": (save_rig(moved, tmp / "perturbed.yaml"), tmp / "from-perturbed.yaml")}
    for label, (rig_path, out) in starts.items():
        summary, seconds = _litmap("calib", "extrinsic", sim.mcap, "--rig", rig_path, "-o", out)
        rows.append(BenchRow(f"extrinsic from {label}: run time", seconds, "s"))
        if "error" in summary:
            rows.append(BenchRow(f"extrinsic from {label}: {summary['error'][:90]}", 0.0, "", "passes", False))
            continue
        start_rig = load_rig(rig_path)
        for cam in load_rig(out).cameras:
            m, deg = transform_error(cam.T_cam_lidar, truth.camera(cam.name).T_cam_lidar)
            m0, deg0 = transform_error(start_rig.camera(cam.name).T_cam_lidar, truth.camera(cam.name).T_cam_lidar)
            rows.append(BenchRow(f"extrinsic from {label}: {cam.name} (start {1000 * m0:.0f} mm / {deg0:.2f}°) mm",
                                 1000 * m, "mm", f"≤ {EXTRINSIC_TARGET[0]:g} mm", 1000 * m <= EXTRINSIC_TARGET[0]))
            rows.append(BenchRow(f"extrinsic from {label}: {cam.name} degrees", deg, "°",
                                 f"≤ {EXTRINSIC_TARGET[1]:g}° ({PAPER})", deg <= EXTRINSIC_TARGET[1]))
        rows.append(BenchRow(f"extrinsic from {label}: cameras passing their own checks",
                             sum(c["passed"] for c in summary["cameras"]), "of 4", "4",
                             all(c["passed"] for c in summary["cameras"])))
    calibrated = starts["nominal"][1]
    if calibrated.exists():
        runs = {"check (4 cameras, one rotation)": ("check", sim.mcap, "--rig", calibrated, "--report", tmp / "check"),
                "refine recording from the calibrated rig (4 cameras, 1 rotation)":
                    ("refine", sim.mcap, "--rig", calibrated, "-o", tmp / "refined.yaml", "--rotations", "1")}
        for label, args in runs.items():
            summary, seconds = _litmap("calib", *args)
            rows.append(BenchRow(f"{label}: run time", seconds, "s"))
            if "error" in summary:
                rows.append(BenchRow(f"{label}: {summary['error'][:90]}", 0.0, "", "runs", False))
                continue
            cams = summary["cameras"].values()
            moved = max((c.get("moved_deg", np.nan) for c in cams), default=np.nan)
            rows.append(BenchRow(f"{label}: largest move of a camera", moved, "°"))
            if label.startswith("refine"):  # what it wrote: a move its halves disagree on stays out of the rig
                written = max((c["moved_deg"] for c in cams if c.get("improved")), default=0.0)
                rows.append(BenchRow(f"{label}: largest move written", written, "°"))
    return rows


def _refine_rows(shared_data: Path, tmp: Path) -> list[BenchRow]:
    import yaml

    from calib.edges import HALVES_APART_DEG
    from calib.rig import load_rig

    rows = []
    for name, image in PJLAB.items():
        folder = shared_data / "lidar_camera_pjlab" / name
        _rig, t = pjlab_rig(folder)
        rig, _t = pjlab_rig(folder, perturbed(t, 1.0, 0.05, np.random.default_rng(3)))
        (tmp / f"{name}.yaml").write_text(yaml.safe_dump(rig))
        out = tmp / f"{name}.out.yaml"
        summary, seconds = _litmap("calib", "refine", folder / "calib.pcd", "--image", f"front={folder / image}",
                                   "--rig", tmp / f"{name}.yaml", "-o", out)
        rows.append(BenchRow(f"refine PJLab {name}: run time", seconds, "s"))
        front = summary.get("cameras", {}).get("front", {})
        halves = front.get("halves")
        if "T_cam_lidar" in front:  # what the alignment found, whether its halves let it be written or not
            rows += _published_rows(f"refine PJLab {name}: the answer found", f"refine PJLab {name}: the answer found",
                                    np.array(front["T_cam_lidar"]), t)
        if halves and "apart_deg" in halves:
            rows.append(BenchRow(f"refine PJLab {name}: the image's halves aligned alone, apart", halves["apart_deg"],
                                 "°", f"≤ {HALVES_APART_DEG:g}° (else not written)", halves["agree"]))
        if "error" in summary or not out.exists():
            why = summary.get("error") or ("not trusted: kept the rig" if halves else "not better: kept the rig")
            rows.append(BenchRow(f"refine PJLab {name}: {why[:90]}", 0.0, "", "passes", False))
            continue
        rows += _published_rows(f"refine PJLab {name} (start 50 mm / 1°): written", f"refine PJLab {name}: written",
                                load_rig(out).camera("front").T_cam_lidar, t)
    return rows


def _published_rows(mm_label: str, deg_label: str, found: np.ndarray, published: np.ndarray) -> list[BenchRow]:
    """How far `found` lies from PJLab's published T, in mm and degrees, against the refine's target."""
    from calib.camera import transform_error

    m, deg = transform_error(found, published)
    return [BenchRow(f"{mm_label}, mm from published T", 1000 * m, "mm", f"≤ {REFINE_TARGET[0]:g} mm",
                     1000 * m <= REFINE_TARGET[0]),
            BenchRow(f"{deg_label}, degrees from published T", deg, "°", f"≤ {REFINE_TARGET[1]:g}°",
                     deg <= REFINE_TARGET[1])]


def _target_rows(shared_data: Path | None, tmp: Path) -> list[BenchRow]:
    import yaml

    from recorder.sim import default_rig, simulate_boards, simulate_chart

    rows = []
    if shared_data is not None:
        summary, seconds = _litmap("calib", "intrinsics", "--camera", "left", shared_data / "checkerboard_opencv",
                                   "--board", "10x7", "--square", "0.025", "--fix-aspect", "-o", tmp / "left.yaml")
        rows += [BenchRow("intrinsics OpenCV samples: RMS (OpenCV 0.393)", summary.get("rms_px", np.nan), "px",
                          "0.393 ± 0.05", abs(summary.get("rms_px", np.nan) - 0.393) <= 0.05),
                 BenchRow("intrinsics OpenCV samples: fx (OpenCV 535.916)", summary.get("fx", np.nan), "px",
                          "± 1 %", abs(summary.get("fx", np.nan) / 535.916 - 1) <= 0.01),
                 BenchRow("intrinsics OpenCV samples: run time", seconds, "s")]
    truth = default_rig(0)
    boards = yaml.safe_load(simulate_boards(truth.camera("cam_front"), tmp / "boards").read_text())
    summary, seconds = _litmap("calib", "intrinsics", "--camera", "cam_front", tmp / "boards", "--board", "10x7",
                               "--square", "0.04", "-o", tmp / "boards.yaml")
    k = np.array(boards["K"])
    worst = max(abs(summary[key] / true - 1) for key, true in
                (("fx", k[0, 0]), ("fy", k[1, 1]), ("cx", k[0, 2]), ("cy", k[1, 2])))
    rows += [BenchRow("intrinsics simulated boards (20): RMS (paper 0.35)", summary["rms_px"], "px", "≤ 0.35",
                      summary["rms_px"] <= 0.35),
             BenchRow("intrinsics simulated boards: worst of fx, fy, cx, cy", 100 * worst, "%", "≤ 0.5 %",
                      worst <= 0.005),
             BenchRow("intrinsics simulated boards: run time", seconds, "s")]
    simulate_chart(truth.camera("cam_front"), tmp / "chart")
    summary, seconds = _litmap("calib", "colour", "--camera", "cam_front", tmp / "chart", "-o", tmp / "chart.yaml")
    rows += [BenchRow("colour simulated chart: lowest R² of R, G, B (paper 0.98)", min(summary["r2"]), "", "≥ 0.99",
                      min(summary["r2"]) >= 0.99),
             BenchRow("colour: median CIEDE2000 to the reference, before", summary["delta_e_before_median"], "ΔE00"),
             BenchRow("colour: median CIEDE2000 to the reference, after", summary["delta_e_after_median"], "ΔE00"),
             BenchRow("colour simulated chart: run time", seconds, "s")]
    from calib.rig import save_rig

    summary, seconds = _litmap("calib", "coverage", save_rig(truth.rig, tmp / "truth.yaml"))
    rows += [BenchRow("coverage: every azimuth seen beyond (paper 1.31 m)", summary["blind_radius_m"], "m"),
             BenchRow("coverage: run time", seconds, "s")]
    return rows


def bench_calib(shared_data: Path | None, repeats: int = 1) -> list[BenchRow]:
    """The calibration figures and run times (one run each: these are accuracy figures, not rates)."""
    with tempfile.TemporaryDirectory(prefix="litmap-bench-calib-") as tmp_name:
        tmp = Path(tmp_name)
        rows = _target_rows(shared_data, tmp)
        if shared_data is not None:
            rows += _refine_rows(shared_data, tmp)
        rows += _extrinsic_rows(tmp)
    return rows
