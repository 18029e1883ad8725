"""The codec on real captures, against velodyne-decoder (an independent decoder) and VeloView's own
expected values."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import velodyne_decoder as vd  # the dev extra's independent oracle

from recorder.imports.pcap import read_capture
from recorder.velodyne import assemble_scans, decode_packets, get_model, load_calibration, view_packets

CASES = {
    "vlp16": ("vlp-16-test-90deg-1-50-frames.pcap", "VLP-16", 0x22, "vlp-16.test", 16),
    "hdl32e": ("monterey-first-100-packets.pcap", "HDL-32E", None, "monterey.test", 8),
}


def _packets(shared_data: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    raw, stamps, _ = read_capture(shared_data / "velodyne" / name)
    return raw, stamps


def _oracle(raw: np.ndarray, stamps: np.ndarray, model: str, patch: int | None) -> list[np.ndarray]:
    config = vd.Config(model={"VLP-16": vd.Model.VLP16, "HDL-32E": vd.Model.HDL32E}[model])
    decoder = vd.StreamDecoder(config)
    scans = []
    for stamp, packet in zip(stamps.tolist(), raw):
        data = bytearray(packet.tobytes())
        if patch is not None:
            data[1205] = patch  # velodyne-decoder refuses the early-firmware product byte
        result = decoder.decode(stamp, data)
        if result is not None:
            scans.append(result[1])
    result = decoder.finish()
    if result is not None:
        scans.append(result[1])
    return scans


@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize("case", CASES)
def test_every_point_matches_velodyne_decoder(shared_data: Path, case: str, backend: str) -> None:
    name, model_name, patch, _, _ = CASES[case]
    raw, stamps = _packets(shared_data, name)
    expected = _oracle(raw, stamps, model_name, patch)
    # litmap decodes the unpatched bytes: the model is set explicitly, the product byte is not trusted
    scans = list(assemble_scans(raw, stamps, get_model(model_name), time_source="sensor", backend=backend))
    assert len(scans) == len(expected) > 10
    for scan, ref in zip(scans, expected):
        assert len(scan) == len(ref), f"rotation {scan.index}"
        assert np.abs(scan.xyz - ref[:, :3]).max() < 1e-3
        np.testing.assert_array_equal(scan.intensity, ref[:, 3].astype(np.uint8))
        np.testing.assert_array_equal(scan.ring, ref[:, 6].astype(np.uint16))
        # velodyne-decoder gives times relative to the scan's last packet, on the sensor clock
        assert np.abs((scan.time - scan.stamp) - ref[:, 4]).max() < 1e-6


def _veloview(path: Path) -> tuple[int, dict[int, int], dict[int, list[tuple[float, ...]]]]:
    frame_count, counts, values, frame = 0, {}, {}, None
    for line in path.read_text().splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "frame_count":
            frame_count = int(parts[1])
        elif parts[0] == "frame":
            frame = int(parts[1])
        elif parts[0] == "point_count":
            counts[frame] = int(parts[1])
        elif parts[0] == "point_values":
            values.setdefault(frame, []).append(tuple(float(p) for p in parts[1:]))
    return frame_count, counts, values


@pytest.mark.parametrize("case", CASES)
def test_frames_match_veloview(shared_data: Path, case: str) -> None:
    """VeloView (2014) starts a new frame at the first *block* whose azimuth wraps past 0°, keeping the
    partial first and last frames; litmap's scans are cut at packets like the ROS driver. Splitting our
    decoded points VeloView's way must give VeloView's frame and point counts exactly."""
    name, model_name, _, test_file, frame_with_values = CASES[case]
    raw, stamps = _packets(shared_data, name)
    frame_count, counts, values = _veloview(shared_data / "velodyne" / test_file)
    points, problems = decode_packets(raw, get_model(model_name), stamps)
    assert problems.count == 0
    block_azimuth = view_packets(raw)["blocks"]["azimuth"].astype(np.int64)[points.packet, points.channel // 32]
    starts = np.r_[0, np.flatnonzero(np.diff(block_azimuth) < 0) + 1]
    sizes = np.diff(np.r_[starts, len(points)])
    assert len(sizes) == frame_count
    for frame, count in counts.items():
        assert sizes[frame] == count, f"frame {frame}"
    # VeloView's axes: x right, y forward (ours: x forward, y left). Its 2014 code applied no vertical
    # offsets, and gave a laser the azimuth of its block (HDL-32E) or of its firing sequence (VLP-16)
    # instead of interpolating per firing: so ranges and heights must agree to 1 mm, and azimuths to
    # within how far the head turns between the block's first firing and this one.
    model = get_model(model_name)
    delay = model.firing_offsets_s(False) - model.firing_offsets_s(False)[:, :1]
    for index, x, y, z, intensity, _flag in values[frame_with_values]:
        i = starts[frame_with_values] + int(index)
        ours = points.xyz[i].astype(np.float64)
        assert points.intensity[i] == intensity
        assert abs(np.hypot(ours[0], ours[1]) - np.hypot(x, y)) < 1e-3
        assert abs(ours[2] - model.vert_offsets_m[points.laser[i]] - z) < 1e-3
        veloview_azimuth = np.degrees(np.arctan2(x, y)) % 360
        turn = delay.ravel()[points.channel[i]] * 360 * 20  # at most 20 rotations/s in these files
        difference = abs((points.azimuth[i] * 0.01 - veloview_azimuth + 180) % 360 - 180)
        assert difference <= turn + 0.011


def test_calibration_files_reproduce_builtin_tables(shared_data: Path, tmp_path: Path) -> None:
    """VeloView's XML for these files has the same angles; ROS YAML round trip through velodyne-decoder's."""
    for xml, name in (("VLP-16.xml", "VLP-16"), ("HDL-32.xml", "HDL-32E")):
        builtin = get_model(name)
        loaded = load_calibration(shared_data / "velodyne" / xml, builtin)
        np.testing.assert_allclose(loaded.vert_angles_deg, builtin.vert_angles_deg, atol=1e-6)
        assert loaded.distance_resolution_m == pytest.approx(0.002)
        assert not loaded.vert_offsets_m.any()  # VeloView's tables carry none: the XML replaces ours
    # a calibration of another laser count is refused, however the file lists its entries (VeloView: 64
    # entries and an `enabled_` list; without that list the count cannot be told and the file is read)
    from recorder.velodyne.calibration import CalibrationError

    with pytest.raises(CalibrationError, match="holds 32 lasers' corrections, the sensor has 16"):
        load_calibration(shared_data / "velodyne" / "HDL-32.xml", get_model("VLP-16"))
    with pytest.raises(CalibrationError, match="holds 32 lasers' corrections, the sensor has 16"):
        load_calibration(Path(vd.__file__).parent / "calibrations" / "VLP-32C.yml", get_model("VLP-16"))
    text = (shared_data / "velodyne" / "VLP-16.xml").read_text()
    start, end = text.index("<enabled_"), text.index("</enabled_>") + len("</enabled_>")
    bare = tmp_path / "VLP-16-without-enabled.xml"
    bare.write_text(text[:start] + text[end:])
    np.testing.assert_allclose(load_calibration(bare, get_model("VLP-16")).vert_angles_deg,
                               get_model("VLP-16").vert_angles_deg, atol=1e-6)
    bundled = Path(vd.__file__).parent / "calibrations" / "VLP-32C.yml"
    vlp32c = load_calibration(bundled, get_model("VLP-32C"))
    np.testing.assert_allclose(vlp32c.rot_corrections_deg, get_model("VLP-32C").rot_corrections_deg, atol=1e-5)
    np.testing.assert_allclose(vlp32c.vert_angles_deg, get_model("VLP-32C").vert_angles_deg, atol=1e-5)
