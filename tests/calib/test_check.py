"""`litmap calib check`: every camera's frame with the LiDAR points drawn over it, and how far the image alignment
would move each camera: nowhere much when the rig is the truth."""

from __future__ import annotations

import json

import cv2
from calib_truth import true_rig
from litmap_cli import litmap

from calib.rig import save_rig


def test_check_draws_every_camera_and_the_truth_stays_put(light, tmp_path):
    rig = save_rig(true_rig(light.truth_yaml), tmp_path / "truth.yaml")
    out = json.loads(litmap("calib", "check", light.mcap, "--rig", rig, "--rotation", "4", "--json").stdout)
    assert out["rotation"] == 4 and set(out["cameras"]) == {"cam_front", "cam_left", "cam_back", "cam_right"}
    for name, cam in out["cameras"].items():
        assert cam["points_drawn"] > 3000, name
        assert cam["moved_deg"] < 0.3 and cam["moved_mm"] < 20, (name, cam)
        png = cv2.imread(str(tmp_path / "truth-report" / "check" / f"check_{name}.png"))
        assert png.shape == (720, 1280, 3)
    result = litmap("calib", "check", light.mcap, "--rig", rig, "--rotation", "99", ok=False)
    assert "--rotation 99: the recording has 10 rotations" in result.stderr
