"""`litmap calib coverage`: Eq. 1's radius against a brute-force search of the horizontal plane, and a rig that
leaves a blind wedge."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
from litmap_cli import litmap

from calib.camera import field_of_view_deg, rotation
from calib.coverage import blind_radius
from calib.rig import load_rig, save_rig
from recorder.sim import default_rig


def _cameras(rig) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """(position xy, facing unit vector xy, half horizontal FOV rad) per camera, straight from the poses."""
    out = []
    for cam in rig.cameras:
        pose = np.linalg.inv(cam.T_cam_lidar)
        facing = pose[:2, 2] / np.linalg.norm(pose[:2, 2])
        out.append((pose[:2, 3], facing, math.radians(field_of_view_deg(cam.K, cam.D, cam.width, cam.height,
                                                                         cam.model)[0]) / 2))
    return out


def _uncovered(cams, phi: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(len(phi), len(r)) True where the point at azimuth phi, radius r is inside no camera's horizontal FOV."""
    q = np.stack([np.cos(phi)[:, None] * r[None, :], np.sin(phi)[:, None] * r[None, :]], -1)
    seen = np.zeros(q.shape[:2], bool)
    for pos, facing, half in cams:
        d = q - pos
        cos = (d @ facing) / np.maximum(np.linalg.norm(d, axis=-1), 1e-12)
        seen |= cos >= math.cos(half)
    return ~seen


def brute_force_radius(rig, reach: float = 3.0) -> float:
    """The farthest point of the plane no camera sees: a grid over the plane, then a fine grid around the worst."""
    cams = _cameras(rig)
    phi = np.radians(np.arange(0, 360, 0.05))
    r = np.arange(0.001, reach, 0.002)
    worst_r, worst_phi = 0.0, 0.0
    for chunk in np.array_split(np.arange(len(phi)), 12):
        blind = _uncovered(cams, phi[chunk], r)
        far = np.where(blind.any(1), r[np.argmax(np.where(blind, r, -1), axis=1)], 0.0)
        k = int(np.argmax(far))
        if far[k] > worst_r:
            worst_r, worst_phi = float(far[k]), float(phi[chunk][k])
    assert worst_r < reach - 0.01, "some azimuth is never seen within reach"
    fine_phi = worst_phi + np.radians(np.linspace(-0.1, 0.1, 801))
    fine_r = np.linspace(worst_r - 0.004, worst_r + 0.004, 801)
    blind = _uncovered(cams, fine_phi, fine_r)
    return float(fine_r[np.flatnonzero(blind.any(0)).max()])


def test_eq1_radius_matches_a_brute_force_search(tmp_path):
    rig = default_rig(0).rig
    ours = blind_radius(rig)
    assert abs(ours - brute_force_radius(rig)) < 0.001, ours
    # a rig turned and shifted about: the cameras no longer symmetric
    rng = np.random.default_rng(5)
    cams = []
    for cam in rig.cameras:
        move = np.eye(4)
        move[:3, :3] = rotation(np.radians([0, rng.uniform(-2, 2), 0]))  # yaw about the camera's y (down) axis
        move[:3, 3] = [rng.uniform(-0.03, 0.03), 0, rng.uniform(-0.03, 0.03)]
        cams.append(replace(cam, T_cam_lidar=move @ cam.T_cam_lidar))
    skewed = replace(rig, cameras=tuple(cams))
    assert abs(blind_radius(skewed) - brute_force_radius(skewed)) < 0.001
    path = tmp_path / "rig.yaml"
    save_rig(skewed, path)
    out = json.loads(litmap("calib", "coverage", path, "--json").stdout)
    assert abs(out["blind_radius_m"] - blind_radius(skewed)) < 1e-9
    assert out["paper_blind_radius_m"] == 1.31 and len(out["pairs"]) == 4
    assert (tmp_path / "rig-report" / "coverage" / "coverage.png").stat().st_size > 10_000


def test_a_blind_wedge_is_reported_not_a_radius(tmp_path):
    rig = default_rig(0).rig
    turn = np.eye(4)
    turn[:3, :3] = rotation(np.radians([0, 20, 0]))  # cam_left turned 20° towards the back
    cams = tuple(replace(c, T_cam_lidar=turn @ c.T_cam_lidar) if c.name == "cam_left" else c for c in rig.cameras)
    path = tmp_path / "rig.yaml"
    save_rig(replace(rig, cameras=cams), path)
    result = litmap("calib", "coverage", path)
    assert "wedge no camera ever sees" in result.stdout and "never (a blind wedge)" in result.stdout
    out = json.loads((tmp_path / "rig-report" / "coverage" / "report.json").read_text())
    assert out["blind_radius_m"] is None


def test_a_rig_without_calibrated_cameras_is_refused(tmp_path):
    path = tmp_path / "rig.yaml"
    rig = default_rig(0).rig
    save_rig(replace(rig, cameras=(replace(rig.cameras[0], T_cam_lidar=None),)), path)
    result = litmap("calib", "coverage", path, ok=False)
    assert result.stderr.startswith("litmap: error: ") and "2 or more cameras" in result.stderr
    assert load_rig(path).cameras[0].T_cam_lidar is None


def test_a_camera_looking_up_is_left_out_not_counted_as_facing_forward(tmp_path):
    """A camera tilted 90° up has no facing in the horizontal plane (its yaw would be atan2(0, 0) = 0,
    forward): it is named and left out, and the front's azimuths are then a blind wedge."""
    rig = default_rig(0).rig
    up = np.eye(4)
    up[:3, :3] = rotation(np.radians([-90, 0, 0]))  # about the camera's x axis: the optical axis turns up
    cams = tuple(replace(c, T_cam_lidar=up @ c.T_cam_lidar) if c.name == "cam_front" else c for c in rig.cameras)
    tilted = replace(rig, cameras=cams)
    from calib.coverage import pair_coverage, tilt_deg

    assert abs(tilt_deg(tilted.camera("cam_front")) - 90) < 1.0
    assert {p.left for p in pair_coverage(tilted)} == {"cam_left", "cam_back", "cam_right"}
    assert math.isinf(blind_radius(tilted)) and math.isfinite(blind_radius(rig))
    path = tmp_path / "rig.yaml"
    save_rig(tilted, path)
    out = json.loads(litmap("calib", "coverage", path, "--json").stdout)
    assert list(out["left_out"]) == ["cam_front"] and len(out["pairs"]) == 3 and out["blind_radius_m"] is None
