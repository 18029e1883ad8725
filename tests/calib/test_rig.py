"""Rig files: round trip, the simulator's rig loads, and every bad field is named."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from calib.rig import RigError, load_rig, rig_from_dict, rig_to_dict, save_rig

GOOD = {
    "lidar": {"model": "puck hi-res", "data_port": 2368},
    "cameras": [
        {"name": "front", "source": "/dev/video0", "width": 1280, "height": 720, "fps": 30,
         "K": [[900, 0, 640], [0, 900, 360], [0, 0, 1]], "D": [0.1, -0.05, 0, 0, 0.01],
         "T_cam_lidar": [[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, -0.05], [0, 0, 0, 1]],
         "colour": {"gains": [1.1, 1.0, 0.9], "offsets": [0.01, 0, -0.02]}},
        {"name": "left", "source": "sim:left", "width": 640, "height": 480, "fps": 15},
    ],
}


def test_round_trip(tmp_path: Path) -> None:
    rig = rig_from_dict(GOOD)
    assert rig.lidar.model == "Puck Hi-Res" and rig.cameras[0].topic == "/front/image_raw/compressed"
    again = load_rig(save_rig(rig, tmp_path / "rig.yaml"))
    assert rig_to_dict(again) == rig_to_dict(rig)
    np.testing.assert_array_equal(again.camera("front").K, GOOD["cameras"][0]["K"])
    assert again.fusion["sync_window_s"] == 0.016 and again.fusion["dark_threshold"] == 0.12


def test_simulator_rig_loads(tmp_path: Path) -> None:
    from recorder.sim import rig as sim_rig

    path = sim_rig.write_rig(sim_rig.default_rig(seed=1), tmp_path / "sim.rig.yaml")
    rig = load_rig(path)
    assert len(rig.cameras) == 4 and all(c.K is not None and c.T_cam_lidar is not None for c in rig.cameras)


@pytest.mark.parametrize(("change", "message"), [
    (lambda d: d["lidar"].update(model="HDL-64E"), "lidar.model: unknown LiDAR model"),
    (lambda d: d["lidar"].update(data_port=70000), "lidar.data_port: expected an integer"),
    (lambda d: d["cameras"][0].update(K=[[1, 2], [3, 4]]), "cameras[0].K: expected shape (3, 3)"),
    (lambda d: d["cameras"][1].pop("width"), "cameras[1].width: missing"),
    (lambda d: d["cameras"][1].update(name="front"), "cameras[1].name: camera name 'front' used twice"),
    (lambda d: d["cameras"][0]["T_cam_lidar"][0].__setitem__(0, 2), "cameras[0].T_cam_lidar: not a rigid"),
    (lambda d: d["cameras"][0].update(fps="fast"), "cameras[0].fps: expected a number"),
])
def test_bad_fields_are_named(tmp_path: Path, change, message: str) -> None:
    data = yaml.safe_load(yaml.safe_dump(GOOD))
    change(data)
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(RigError) as err:
        load_rig(path)
    assert str(err.value).startswith(f"{path}: {message}") and "\n" not in str(err.value)


def test_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(RigError, match="cannot read rig file"):
        load_rig(tmp_path / "missing.yaml")
    (tmp_path / "bad.yaml").write_text("lidar: [unclosed")
    with pytest.raises(RigError, match="not valid YAML"):
        load_rig(tmp_path / "bad.yaml")
