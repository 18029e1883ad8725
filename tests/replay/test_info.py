"""`litmap info` reads every kind of simulated recording cleanly: rates, drops and loss as simulated."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from litmap_cli import litmap

PUCK_PACKETS_PER_S = 1.0 / (12 * 2 * 55.296e-6)  # 753.5


def _info(path: Path) -> dict:
    return json.loads(litmap("info", path, "--json").stdout)


def _check(info: dict, cameras: tuple[str, ...], model: str, packets_per_s: float, mode: str) -> None:
    assert info["format"] == "mcap" and not info["truncated"]
    assert set(info["cameras"]) == set(cameras)
    for name in cameras:
        cam = info["cameras"][name]
        assert abs(cam["rate_hz"] - 30.0) < 0.5, (name, cam)
        assert cam["estimated_dropped"] == 0 and cam["gaps"] == 0, (name, cam)
        assert info["topics"][f"/{name}/camera_info"]["messages"] >= 1
    lid = info["lidar"]
    assert lid["model"] == model
    assert lid["return_mode"] == mode
    assert abs(lid["packet_rate_hz"] - packets_per_s) < 0.005 * packets_per_s, lid
    assert lid["estimated_lost_packets"] == 0 and lid["lost_packets_by_azimuth"] == 0, lid
    assert lid["lost_packets_by_timestamp"] == 0 and lid["receive_gaps"] == [], lid
    assert abs(lid["rotation_hz"] - 10.0) < 0.05, lid


ALL = ("cam_front", "cam_left", "cam_back", "cam_right")


@pytest.mark.parametrize(("fixture", "cameras", "model", "rate", "mode"), [
    ("light", ALL, "Puck Hi-Res", PUCK_PACKETS_PER_S, "strongest"),
    ("walk", ALL, "Puck Hi-Res", PUCK_PACKETS_PER_S, "strongest"),
    ("calib_moving", ("cam_left", "cam_back"), "Puck Hi-Res", PUCK_PACKETS_PER_S, "strongest"),
    ("vlp16", (), "VLP-16", PUCK_PACKETS_PER_S, "strongest"),
    ("dual_lidar", (), "Puck Hi-Res", 2 * PUCK_PACKETS_PER_S, "dual"),
])
def test_info_reads_simulated_recordings(request, fixture, cameras, model, rate, mode):
    rec = request.getfixturevalue(fixture)
    info = _info(rec.mcap)
    _check(info, cameras, model, rate, mode)
    assert info["metadata"]["litmap"]["source"] == "litmap sim"
