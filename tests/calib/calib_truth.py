"""The simulator's true rig, and rigs moved away from it by a known amount: where calibration tests start."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from calib.camera import transform_error
from calib.rig import Rig, rig_from_dict, save_rig
from replay.bench_calib import perturbed as bench_perturbed


def true_rig(truth_yaml: Path) -> Rig:
    return rig_from_dict(yaml.safe_load(Path(truth_yaml).read_text())["rig"])


def perturbed(t_cam_lidar: np.ndarray, deg: float, metres: float, seed: int) -> np.ndarray:
    """T moved by exactly `deg` about a random axis and `metres` along a random direction (camera frame)."""
    out = bench_perturbed(t_cam_lidar, deg, metres, np.random.default_rng(seed))
    assert np.allclose(transform_error(out, t_cam_lidar), (metres, deg), atol=1e-9)
    return out


def write_perturbed(rig: Rig, path: Path, deg: float, metres: float, cameras: tuple[str, ...] | None = None,
                    seed: int = 0) -> Path:
    """`rig` with each camera named (all when None) perturbed, written to `path`."""
    cams = tuple(replace(c, T_cam_lidar=perturbed(c.T_cam_lidar, deg, metres, seed + k))
                 if cameras is None or c.name in cameras else c for k, c in enumerate(rig.cameras))
    save_rig(replace(rig, cameras=cams), path)
    return path


def errors(rig: Rig, truth: Rig) -> dict[str, tuple[float, float]]:
    """Per camera (mm, degrees) of T_cam_lidar from the truth."""
    out = {}
    for cam in rig.cameras:
        m, deg = transform_error(cam.T_cam_lidar, truth.camera(cam.name).T_cam_lidar)
        out[cam.name] = (1000 * m, deg)
    return out
