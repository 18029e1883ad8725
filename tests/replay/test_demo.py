"""`litmap demo`'s calibration glue: the calib commands run in the demo's process give their JSON summaries,
a refusal reaches the demo as one error (it then keeps the nominal extrinsics), and the table says which
cameras were refused. The whole demo is `make demo` (its figures are in the README)."""

from __future__ import annotations

import pytest

from calib.coverage import blind_radius
from calib.rig import save_rig
from recorder.sim import default_rig
from replay.demo import CalibrationRow, DemoReport, _calib_command


def test_calib_commands_run_in_process(tmp_path):
    rig = default_rig(0).rig
    summary = _calib_command("coverage", save_rig(rig, tmp_path / "rig.yaml"))
    assert summary["command"] == "coverage"
    assert summary["blind_radius_m"] == pytest.approx(blind_radius(rig), abs=1e-9)


def test_a_refused_extrinsic_calibration_is_one_error(light, tmp_path):
    """The still LIGHT recording has no holds to calibrate from: the command refuses, the rig stays as it was."""
    rig_path = save_rig(default_rig(3).rig, tmp_path / "rig.yaml")
    before = rig_path.read_bytes()
    with pytest.raises(ValueError) as err:
        _calib_command("extrinsic", light.mcap, "--rig", rig_path)
    assert "\n" not in str(err.value) and str(err.value)
    assert rig_path.read_bytes() == before


def test_the_calibration_table_says_which_were_refused():
    report = DemoReport(rig="", calibration=[
        CalibrationRow("cam_front", 42.4, 3.5, 2.8, 0.088, 0.08, 1.19, 5.91, 2.45),
        CalibrationRow("cam_left", 31.6, 2.21, None, None, 0.02, 1.17, 5.33, 1.33)])
    lines = report.calibration_table().splitlines()
    assert "| cam_front | 42.4 mm / 3.50° | 2.8 mm / 0.088° |" in lines[2]
    assert "| cam_left | 31.6 mm / 2.21° | refused |" in lines[3]
