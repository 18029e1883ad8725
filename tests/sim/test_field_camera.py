"""The field profile's webcams, measured on recorded frames and stamps against their configured values
(the measurements are in field_measures.py, shared with the simulator benchmark)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from field_measures import (
    decode,
    images,
    measure_falloff,
    measure_flicker_bands,
    measure_frame_rates,
    measure_shadows,
    measure_stamps,
    measure_truth_agreement,
    measure_vignetting,
    profile_of,
)

from recorder.sim import load_truth
from recorder.sim.isp import sensor_maps
from recorder.sim.rig import default_rig


def test_brightness_falls_off_with_distance_as_configured(field_steady):
    """Wall pixels of the front and back cameras, split by the light the configured lamps give them (inverse
    square, cosine, shadows: the measurement's own model of the truth's lamp list) into the dimmest and the
    brightest tenth: the light differs several times between them, and the measured signal follows it
    (measured / expected agree to 15 % between the two, and are near 1: --lux is honoured)."""
    m = measure_falloff(field_steady.mcap)
    assert m["n_bright"] > 1000 and m["n_dim"] > 1000, m
    assert m["e_bright"] / m["e_dim"] > 2.5, m  # the light falls off
    assert abs(m["bright"] / m["dim"] - 1) < 0.15, m  # as configured
    assert 0.8 < m["bright"] < 1.2, m  # and its level is the configured one (--lux at the reference)


def test_shadow_pixels_darker_than_lit_ones(field_steady):
    """Floor pixels behind objects (as the fixtures see them) are darker than the lit floor around them, by
    what the lamps' geometry says: measured / expected (with shadows) agrees between the two sets, while
    measured / unshadowed expected is clearly lower in the shadows."""
    m = measure_shadows(field_steady.mcap)
    assert min(m["n_shadow"], m["n_sunny"]) > 300, m
    assert abs(m["shadow"] / m["sunny"] - 1) < 0.2, m
    assert m["measured_darkening"] < 0.85, m


def test_vignetting_corner_over_centre():
    """A uniform grey through a webcam (sensor noise, fixed pattern, ISP, JPEG): patches near the corners over
    the centre follow the configured falloff, and the corners read the configured corner/centre ratio."""
    for name, (configured, measured, worst) in measure_vignetting().items():
        assert worst < 0.03, (name, worst)
        assert abs(measured - configured) < 0.03, (name, measured, configured)


def test_frame_rate_drops_and_exposure_grows_in_the_dark(field_light, field_dark):
    """At 0.5 lx every webcam runs at its longest exposure and largest gain, and its frame rate drops to the
    highest rate it offers that holds that exposure; at 480 lx they run at 30 fps with short exposures."""
    dark, light = measure_frame_rates(field_dark.mcap), measure_frame_rates(field_light.mcap)
    for name, (expected, fps, exposure, gain, max_exposure, max_gain) in dark.items():
        assert expected < 30
        assert abs(fps - expected) < 0.1 * expected, (name, fps, expected)
        assert abs(exposure - max_exposure) < 1e-6 and gain == max_gain, (name, exposure, gain)
        _, lit_fps, lit_exposure, _, _, _ = light[name]
        assert abs(lit_fps - 30) < 3, (name, lit_fps)
        assert lit_exposure < 1 / 30 and lit_exposure < max_exposure / 2


def test_dark_frames_are_mostly_black_with_lit_patches(field_dark):
    """A 0.5 lx frame is not a dark copy of a lit one: most pixels are near black, a few lamps saturate."""
    for camera in ("cam_front", "cam_back"):
        msgs, _ = images(field_dark.mcap, camera)
        grey = cv2.cvtColor(decode(msgs[-1]), cv2.COLOR_BGR2GRAY)
        assert np.mean(grey < 40) > 0.5, camera
        assert np.mean(grey > 200) > 0.0002, camera  # lamps and what they light


def test_stamp_latency_drops_and_repeats_match(field_timing):
    """Stamps minus capture times average the camera's configured latency bias; the frames missing from the
    recording (found from the stamps alone) are the dropped ones, at about the configured rate; repeats carry
    the frame before's bytes."""
    m = measure_stamps(field_timing.mcap, "cam_right")
    assert abs(m["latency"] - m["latency_configured"]) < 0.002, m
    assert abs(m["jitter"] - m["jitter_configured"]) < 0.4 * m["jitter_configured"], m
    assert m["drops_measured"] == m["drops_true"], m
    n, p = m["frames"], m["drop_rate"]
    assert abs(m["drops_true"] / n - p) < 3 * np.sqrt(p * (1 - p) / n) + 1 / n, m
    assert m["repeats_measured"] == m["repeats_true"] > 0, m


def test_mains_flicker_bands_roll_through_frames(field_light):
    """With 50 Hz mains the fixtures' light ripples at 100 Hz and each row of the rolling shutter integrates
    it over its own exposure window: horizontal bands that move from frame to frame. Two frames' row profiles
    differ as the truth's flicker model (depth, phase, exposure, readout) says."""
    m = measure_flicker_bands(field_light.mcap, "cam_back")  # faces away from the headlamp: fixtures' light
    assert m["swing_expected"] > 0.06, m  # the bands are there to see
    assert m["corr"] > 0.9, m
    assert 0.75 < m["slope"] < 1.25, m


def test_jpeg_quality_follows_the_bitrate(field_light):
    """JPEG quality is not fixed: each webcam's rate control moves it towards its bitrate budget."""
    truth, arrays = load_truth(field_light.mcap)
    rig = default_rig(truth["seed"], profile=profile_of(truth))
    for cam_truth in rig.cameras:
        q = arrays[f"{cam_truth.name}/jpeg_quality"]
        msgs, _ = images(field_light.mcap, cam_truth.name)
        sizes = np.array([len(m.data) for m in msgs[-5:]])
        budget = cam_truth.field.bitrate_bps / 8 / 30
        assert len(set(q.tolist())) > 1
        assert np.all((sizes < 1.6 * budget) | (q[-5:] == cam_truth.field.jpeg_quality_range[0]))


def test_truth_records_the_webcams(field_light):
    truth, arrays = load_truth(field_light.mcap)
    assert truth["profile"]["name"] == "field"
    for cam in truth["cameras"]:
        f = cam["field"]
        assert 0.02 <= f["latency_s"] <= 0.07 and len(f["mixing"]) == 3
        m = np.array(f["mixing"])
        assert np.allclose(m.sum(1), 1) and np.all(np.diag(m) < 0.97)
        name = cam["name"]
        for col in ("awb_r", "awb_g", "awb_b", "jpeg_quality", "fps", "delivered", "stamp_t"):
            assert len(arrays[f"{name}/{col}"]) == len(arrays[f"{name}/capture_t"])
        np.testing.assert_allclose(arrays[f"{name}/mixing"], m)
    assert {lamp["kind"] for lamp in truth["lighting"]["lamps"]} == {"fixture", "headlamp"}
    assert len({lamp["cct_k"] for lamp in truth["lighting"]["lamps"]}) == len(truth["lighting"]["lamps"])


def test_hot_pixels_and_fixed_pattern_in_dark_frames(field_dark):
    """The hot pixels the camera's maps hold show in its dark frames as isolated bright dots, in every frame."""
    truth, _ = load_truth(field_dark.mcap)
    cam_truth = default_rig(truth["seed"], profile=profile_of(truth)).camera("cam_left")
    maps = sensor_maps(cam_truth, truth["seed"], 1)
    msgs, _ = images(field_dark.mcap, "cam_left")
    hot = maps.hot_index[maps.hot_e_per_s > 1500]
    ys, xs = np.unravel_index(hot, (cam_truth.camera.height, cam_truth.camera.width))
    for msg in msgs[:3]:
        g = cv2.cvtColor(decode(msg), cv2.COLOR_BGR2GRAY)
        lift = (g.astype(float) - cv2.medianBlur(g, 5))[ys, xs]
        assert np.median(lift) > 10, np.median(lift)


@pytest.mark.parametrize("camera", ["cam_front", "cam_left"])
def test_truth_agrees_with_the_data(field_light, camera):
    """LiDAR points (less the truth's per-laser offsets) projected with the true rig: their range matches the
    rendered depth at their pixel (median < 2 mm), and points at depth steps land on the frame's edges, which
    the hand-measured nominal rig misses."""
    m = measure_truth_agreement(field_light.mcap, camera)
    assert m["compared"] > 3000 and m["edge_points"] > 40, m
    assert abs(m["median_diff"]) < 0.002, m
    assert m["edge_hit"] > m["edge_base"] + 0.25, m
    assert m["edge_hit_nominal"] < m["edge_hit"] - 0.15, m
