"""`litmap calib`: every subcommand documented, usage errors in one line, outputs never over inputs."""

from __future__ import annotations

import pytest
from litmap_cli import litmap

SUBCOMMANDS = ("intrinsics", "colour", "extrinsic", "refine", "latency", "coverage", "check")


def test_every_subcommand_has_help() -> None:
    top = litmap("calib", "--help").stdout
    for name in SUBCOMMANDS:
        assert name in top
        out = litmap("calib", name, "--help").stdout
        assert "Usage:" in out and "--json" in out
    assert "calib" in litmap("--help").stdout


@pytest.mark.parametrize("args, why", [
    (["intrinsics", "--camera", "c", "nowhere/", "--board", "10x7", "--square", "0.04"], "does not exist"),
    (["extrinsic", "nowhere.mcap"], "does not exist"),
    (["coverage"], "Missing argument"),
])
def test_usage_errors_are_one_line(args, why) -> None:
    result = litmap("calib", *args, ok=False)
    assert result.stderr.startswith("litmap: error: calib ") and result.stderr.count("\n") == 1, result.stderr
    assert why in result.stderr


def test_the_rig_is_never_written_over_an_input(shared_data, tmp_path) -> None:
    folder = shared_data / "checkerboard_opencv"
    result = litmap("calib", "intrinsics", "--camera", "left", folder / "left01.jpg", "--board", "10x7",
                    "--square", "0.025", "-o", folder / "left01.jpg", ok=False)
    assert result.stderr.startswith("litmap: error: ") and "input" in result.stderr
    first = tmp_path / "rig.yaml"
    first.write_text("not a rig")
    result = litmap("calib", "intrinsics", "--camera", "left", folder, "--board", "10x7", "--square", "0.025",
                    "-o", first, ok=False)
    assert "--force" in result.stderr and first.read_text() == "not a rig"


def test_a_camera_once_blurred_keeps_that_reason() -> None:
    """The retry without the blur test is for cameras whose frames were all blurred; a later rotation with no
    frame at all (the camera stopped first) must not hide that."""
    from replay.calib_commands import _note_reasons

    reasons: dict[str, str] = {}
    for missing in ({"cam_front": "blurred"}, {"cam_front": "blurred", "cam_left": "no image topic in the recording"},
                    {"cam_front": "no frame within 50 ms"}):
        _note_reasons(reasons, missing)
    assert reasons == {"cam_front": "blurred", "cam_left": "no image topic in the recording"}
