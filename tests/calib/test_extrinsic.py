"""`litmap calib extrinsic`: a short simulated calibration capture back to the simulator's truth, from the
nominal rig and from one perturbed by 5° / 10 cm, and the captures it must refuse. The 20 s capture on the
field profile, every camera, is `litmap bench calib`."""

from __future__ import annotations

import json

import numpy as np
import pytest
from calib_truth import errors, true_rig, write_perturbed
from litmap_cli import litmap, litmap_started
from recordings import RECORDINGS, recording

from calib.extrinsics import ExtrinsicError, calibrate_extrinsics
from calib.rig import load_rig
from replay.calib_recording import read_capture

CAMERAS = RECORDINGS["capture7"][1]["cameras"]  # neighbours, so their views overlap


@pytest.fixture(scope="module")
def capture7(sim_dir):
    """7 s of the `calib` scenario (still 2 s, then two moves with holds), two cameras."""
    return recording(sim_dir, "capture7")


@pytest.fixture(scope="module")
def from_perturbed(capture7, tmp_path_factory):
    """`calib extrinsic` from every camera 5° / 10 cm off, started in the background as soon as the capture
    exists (it takes a core for a minute; the refusal tests run meanwhile)."""
    tmp = tmp_path_factory.mktemp("extrinsic")
    rig = write_perturbed(load_rig(capture7.rig_yaml), tmp / "start.yaml", 5.0, 0.10, seed=5)
    started = litmap_started("calib", "extrinsic", capture7.mcap, "--rig", rig, "-o", tmp / "calibrated.yaml",
                             "--json")
    yield started, tmp
    started.stop()


# the tests that need `from_perturbed` come first and last: the refusals in between run beside it


def test_images_sfm_cannot_register_are_refused(capture7, from_perturbed, tmp_path):
    """The same capture with every hold image a featureless grey (a lens cap in a lit room): the LiDAR side is
    fine, SfM registers nothing, and the refusal says so per camera."""
    capture = read_capture(capture7.mcap, load_rig(capture7.rig_yaml))
    rng = np.random.default_rng(0)
    for hold in capture.holds:
        for name, img in hold.images.items():
            hold.images[name] = np.clip(128 + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)
    with pytest.raises(ExtrinsicError, match="SfM registered too few images: cam_front: SfM registered 0 of its"):
        calibrate_extrinsics(capture, tmp_path, check_images=False)


def test_a_recording_without_motion_is_refused(light, tmp_path):
    """The `eval` scenario stands still: one viewpoint, nothing for SfM to triangulate from."""
    result = litmap("calib", "extrinsic", light.mcap, "--rig", light.rig_yaml, "-o", tmp_path / "out.yaml", ok=False)
    assert result.stderr.startswith("litmap: error: the rig did not move") and result.stderr.count("\n") == 1
    assert "move it 10–30 cm" in result.stderr
    assert not (tmp_path / "out.yaml").exists()


def test_a_dark_recording_is_refused(dark, tmp_path):
    result = litmap("calib", "extrinsic", dark.mcap, "--rig", dark.rig_yaml, "-o", tmp_path / "out.yaml", ok=False)
    assert result.stderr.startswith("litmap: error: every camera's frames are dark"), result.stderr
    assert "lights on" in result.stderr and result.stderr.count("\n") == 1


def test_a_capture_too_short_is_refused(vlp16, tmp_path):
    result = litmap("calib", "extrinsic", vlp16.mcap, "--rig", vlp16.rig_yaml, "-o", tmp_path / "out.yaml", ok=False)
    assert result.stderr.startswith("litmap: error: ") and result.stderr.count("\n") == 1, result.stderr
    assert "s of LiDAR rotations; a calibration capture needs" in result.stderr and "10–20 s" in result.stderr


def test_short_capture_back_to_the_truth(capture7, from_perturbed):
    """From every camera 5° / 10 cm off (the nominal start, a fraction of a degree off, is `litmap bench
    calib`'s, on the field profile)."""
    truth = true_rig(capture7.truth_yaml)
    started, tmp_path = from_perturbed
    out = tmp_path / "calibrated.yaml"
    result = started.result()
    summary = json.loads(result.stdout)
    assert summary["passed"] and summary["holds"] >= 3
    assert summary["sfm"]["registered"] == summary["sfm"]["images"]
    for name, (mm, deg) in errors(load_rig(out), truth).items():
        print(f"extrinsic 7 s from 5° / 10 cm: {name} {mm:.1f} mm / {deg:.3f}°")
        assert mm <= 10.0 and deg <= 0.2, (name, mm, deg)
    cams = {c["camera"]: c for c in summary["cameras"]}
    assert set(cams) == set(CAMERAS)
    assert all(c["moved_from_start_deg"] > 4.0 and c["moved_from_start_mm"] > 80 for c in cams.values())
    for c in cams.values():
        assert c["passed"] and c["reprojection_px"] < 1.0 and c["anchored_points"] >= 40
        assert c["image_check"]["moved_deg"] <= 0.3
    report = tmp_path / "calibrated-report" / "extrinsic"
    assert {f"overlay_{n}.png" for n in CAMERAS} <= {p.name for p in report.iterdir()}
