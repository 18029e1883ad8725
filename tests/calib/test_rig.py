"""Rig files: round trip, the simulator's rig loads, and every wrong field is refused in one line naming it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from calib.rig import FusionSettings, RigError, dump_rig, load_rig, parse_rig, rig_from_dict, rig_to_dict, save_rig

GOOD = {
    "lidar": {"model": "puck hi-res", "data_port": 2368, "sensor_ip": "192.168.1.201"},
    "cameras": [
        {"name": "front", "source": "/dev/video0", "width": 1280, "height": 720, "fps": 30, "gain_unity": 64,
         "latency_s": 0.04,
         "K": [[900, 0, 640], [0, 900, 360], [0, 0, 1]], "D": [0.1, -0.05, 0, 0, 0.01],
         "T_cam_lidar": [[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, -0.05], [0, 0, 0, 1]],
         "colour": {"gains": [1.1, 1.0, 0.9], "offsets": [0.01, 0, -0.02]}},
        {"name": "left", "source": "testpattern:left", "width": 640, "height": 480, "fps": 15},
        {"name": "fish", "source": "1", "width": 800, "height": 800, "fps": 30, "model": "fisheye",
         "K": [[300, 0, 400], [0, 300, 400], [0, 0, 1]], "D": [0.01, -0.002, 0.0, 0.0],
         "colour": {"matrix": [[1.1, -0.05, 0], [0, 1, 0], [0, 0.02, 0.95]]}},
    ],
    "fusion": {"dark_threshold": 0.1},
}


def test_round_trip(tmp_path: Path) -> None:
    rig = rig_from_dict(GOOD)
    assert rig.lidar.model == "Puck Hi-Res" and rig.lidar.sensor_ip == "192.168.1.201"
    assert rig.fusion == FusionSettings(dark_threshold=0.1)
    again = load_rig(save_rig(rig, tmp_path / "rig.yaml"))
    assert rig_to_dict(again) == rig_to_dict(rig)
    assert parse_rig(dump_rig(rig)).fusion == rig.fusion
    np.testing.assert_array_equal(again.camera("front").K, GOOD["cameras"][0]["K"])
    np.testing.assert_array_equal(again.camera("fish").colour_matrix, GOOD["cameras"][2]["colour"]["matrix"])
    assert again.camera("front").calibrated and not again.camera("left").calibrated
    assert again.camera("front").gain_unity == 64 and again.camera("left").gain_unity is None
    assert again.camera("front").latency_s == 0.04 and again.camera("left").latency_s == 0.0
    assert again.fusion.sync_window_s == 0.016 and again.fusion.blur_threshold == 150.0
    with pytest.raises(KeyError, match="no camera 'rear'"):
        rig.camera("rear")


def test_simulator_rig_loads(tmp_path: Path) -> None:
    from recorder.sim import default_rig

    truth = default_rig(seed=1)
    rig = load_rig(save_rig(truth.rig, tmp_path / "sim.rig.yaml"))
    assert [c.name for c in rig.cameras] == [c.name for c in truth.cameras]
    for a, b in zip(truth.rig.cameras, rig.cameras):
        assert b.source == f"sim:{a.name}"
        np.testing.assert_allclose(b.K, a.K, atol=1e-9)
        np.testing.assert_allclose(b.T_cam_lidar, a.T_cam_lidar, atol=1e-12)
        np.testing.assert_allclose(b.colour_gains, a.colour_gains, atol=1e-12)


def _mirror(d):
    d["cameras"][0]["T_cam_lidar"] = [[0, 1, 0, 0], [0, 0, -1, 0], [1, 0, 0, -0.05], [0, 0, 0, 1]]


# (change to GOOD, the start of the message after "FILE: ")
BAD = [
    (lambda d: d["lidar"].update(model="HDL-64E"), "lidar.model: unknown LiDAR model"),
    (lambda d: d["lidar"].update(data_port=70000), "lidar.data_port: expected an integer"),
    (lambda d: d["lidar"].update(rpm=float("nan")), "lidar.rpm: expected a finite number"),
    (lambda d: d["lidar"].update(rpm=float("inf")), "lidar.rpm: expected a finite number"),
    (lambda d: d["lidar"].update(rpm=60), "lidar.rpm: must be in [300, 1200]"),
    (lambda d: d["lidar"].update(sensor_ip="banana"), "lidar.sensor_ip: expected an IP address"),
    (lambda d: d["lidar"].update(position_port=2368), "lidar.position_port: same as data_port"),
    (lambda d: d["lidar"].update(Model="VLP-16"), "lidar.Model: unknown field; did you mean 'model'?"),
    (lambda d: d["lidar"].update(topic="/points"), "lidar.topic: recordings use fixed topic names"),
    (lambda d: d["cameras"][0].update(K=[[1, 2], [3, 4]]), "cameras[0].K: expected shape (3, 3)"),
    (lambda d: d["cameras"][0].update(K=[[-900, 0, 640], [0, 900, 360], [0, 0, 1]]),
     "cameras[0].K: focal lengths must be positive"),
    (lambda d: d["cameras"][0].update(K=[[900, 0, 1640], [0, 900, 360], [0, 0, 1]]),
     "cameras[0].K: principal point (1640, 360) lies outside the 1280×720 image"),
    (lambda d: d["cameras"][0].update(D=[0.1, 0.2, 0.3]), "cameras[0].D: a pinhole lens takes 4 or 5 or 8"),
    (lambda d: d["cameras"][2].update(D=[0.1, 0.2, 0.3, 0.4, 0.5]), "cameras[2].D: a fisheye lens takes 4"),
    (lambda d: d["cameras"][1].pop("width"), "cameras[1].width: missing"),
    (lambda d: d["cameras"][1].update(name="front"), "cameras[1].name: camera name 'front' used twice"),
    (lambda d: d["cameras"][1].update(name=""), "cameras[1].name: must not be empty"),
    (lambda d: d["cameras"][1].update(name="../../evil name"), "cameras[1].name: camera names become topics"),
    (lambda d: d["cameras"][0]["T_cam_lidar"][0].__setitem__(0, 2), "cameras[0].T_cam_lidar: not a rigid"),
    (_mirror, "cameras[0].T_cam_lidar: not a rigid"),
    (lambda d: d["cameras"][0]["T_cam_lidar"][0].__setitem__(3, float("nan")),
     "cameras[0].T_cam_lidar: holds NaN or infinite values"),
    (lambda d: d["cameras"][0].update(fps="fast"), "cameras[0].fps: expected a number"),
    (lambda d: d["cameras"][0].update(gain_unity=0), "cameras[0].gain_unity: must be in (0, 1e+06]"),
    (lambda d: d["cameras"][0].update(latency_s=2), "cameras[0].latency_s: must be in [0, 1]"),
    (lambda d: d["cameras"][0].update(fps=-30), "cameras[0].fps: must be in [0.1, 1000]"),
    (lambda d: d["cameras"][0].update(fps=float("inf")), "cameras[0].fps: expected a finite number"),
    (lambda d: d["cameras"][0].update(fps=float("nan")), "cameras[0].fps: expected a finite number"),
    (lambda d: d["cameras"][0].update(fps=1e-9), "cameras[0].fps: must be in [0.1, 1000]"),
    (lambda d: d["cameras"][0].update(T_cam_Lidar=[[1, 0, 0, 0]] * 4),
     "cameras[0].T_cam_Lidar: unknown field; did you mean 'T_cam_lidar'?"),
    (lambda d: d["cameras"][0].update(colour={"gain": [1, 1, 1]}),
     "cameras[0].colour.gain: unknown field; did you mean 'gains'?"),
    (lambda d: d["cameras"][0].update(colour={"gains": [1, 0, 1]}), "cameras[0].colour.gains: must be positive"),
    (lambda d: d.update(fusion={"dark_treshold": 0.5}),
     "fusion.dark_treshold: unknown field; did you mean 'dark_threshold'?"),
    (lambda d: d.update(fusion={"dark_threshold": 1.5}), "fusion.dark_threshold: must be in [0, 1]"),
    (lambda d: d.update(fusion=float("nan")), "fusion: expected a mapping, got float"),
    (lambda d: d.update(cameras={"name": "x"}), "cameras: expected a list, got dict"),
    (lambda d: d.update(camera=[]), "camera: unknown field; did you mean 'cameras'?"),
]


@pytest.mark.parametrize(("change", "message"), BAD, ids=[m.split(":")[0] + "-" + str(i) for i, (_, m) in
                                                         enumerate(BAD)])
def test_bad_fields_are_named(tmp_path: Path, change, message: str) -> None:
    data = yaml.safe_load(yaml.safe_dump(GOOD))
    change(data)
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(RigError) as err:
        load_rig(path)
    assert str(err.value).startswith(f"{path}: {message}"), str(err.value)
    assert "\n" not in str(err.value)


def test_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(RigError, match="cannot read rig file"):
        load_rig(tmp_path / "missing.yaml")
    (tmp_path / "bad.yaml").write_text("lidar: [unclosed")
    with pytest.raises(RigError, match=r"bad.yaml: not valid YAML \(line 1\)"):
        load_rig(tmp_path / "bad.yaml")
    (tmp_path / "binary.yaml").write_bytes(b"lidar:\n\x89PNG\r\n\x1a\n\x00\x00\xff\xfe")
    with pytest.raises(RigError, match="binary.yaml: not a text rig file"):
        load_rig(tmp_path / "binary.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(RigError, match="list.yaml: top level: expected a mapping, got list"):
        load_rig(tmp_path / "list.yaml")
