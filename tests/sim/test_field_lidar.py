"""The field profile's LiDAR, measured on decoded packets: dropouts, per-laser biases, the walking person."""

from __future__ import annotations

import numpy as np
from field_measures import lidar_packets, measure_dropouts, measure_laser_offsets, profile_of

from recorder.sim import build_scene, load_truth, make_trajectory
from recorder.sim.person import Person
from recorder.sim.record import EPOCH_US
from recorder.velodyne import decode_packets, get_model


def test_dropouts_rise_with_range_and_fall_with_reflectivity(field_lidar_flat):
    """The share of firings without a return, binned by the true range and by the surface's reflectivity,
    rises with range and falls with reflectivity, and matches the sensor's configured detection model."""
    m = measure_dropouts(field_lidar_flat.mcap)
    for lo, hi, share, predicted, n in m["by_range"]:
        assert n > 2000, (lo, hi, n)
        sigma = np.sqrt(predicted * (1 - predicted) / n)
        assert abs(share - predicted) < 0.01 + 4 * sigma, (lo, hi, share, predicted)
    shares = [b[2] for b in m["by_range"]]
    assert np.all(np.diff(shares) > 0), shares
    assert shares[0] < 0.02 and shares[-1] > 0.1, shares
    by_refl = [b[2] for b in m["by_reflectivity"]]
    assert all(b[4] > 1000 for b in m["by_reflectivity"]), m["by_reflectivity"]
    assert np.all(np.diff(by_refl) < 0), by_refl
    assert m["hit_share"] > 0.999  # every one of these firings met a surface (the ideal returned them all)


def test_each_lasers_range_offset_recovered_from_flat_walls(field_lidar_flat):
    """Decoded ranges minus the true ranges to the flat walls, per laser: the median is that laser's range
    offset in the truth to 5 mm (the offsets themselves are centimetres)."""
    m = measure_laser_offsets(field_lidar_flat.mcap)
    assert np.ptp(m["true"]) > 0.04  # a few centimetres between lasers
    assert np.all(m["points"] > 300), m["points"]
    err = np.abs(m["recovered"] - m["true"])
    assert np.all(err < 0.005), err


def test_per_laser_intensity_gains(field_lidar_flat):
    """Each laser's median intensity follows its gain in the truth (no longer 22-24 for every ring)."""
    m = measure_laser_offsets(field_lidar_flat.mcap)
    assert np.ptp(m["intensity"]) > 5
    assert np.corrcoef(m["gains"], m["intensity"] / np.median(m["intensity"]))[0, 1] > 0.5


def test_mixed_pixels_and_dust(field_lidar_flat):
    """Some returns lie between a foreground edge and the wall behind (mixed pixels), a few float in the air
    near the sensor (dust): points far from every surface, which the ideal profile never makes."""
    truth, _ = load_truth(field_lidar_flat.mcap)
    model = get_model(truth["lidar"]["model"])
    packets, stamps = lidar_packets(field_lidar_flat.mcap)
    pts, _ = decode_packets(packets, model, stamps * 1e-9)
    scene = build_scene(truth["scene"]["seed"], profile_of(truth))
    pose = make_trajectory("eval").poses(0.0)
    off = scene.distance(pts.xyz.astype(np.float64) @ pose[:3, :3].T + pose[:3, 3])
    floating = (off > 0.15) & (pts.distance < 3.0)
    between = (off > 0.15) & (pts.distance >= 3.0)
    assert 0.00005 < floating.mean() < 0.002, floating.mean()
    assert between.sum() > 20


def test_walking_person_in_the_scans(field_walk_lidar):
    """The walk's person is in the LiDAR data: points on their surface at each firing's time, and their vest's
    retro-reflective bands return intensities above 100."""
    truth, arrays = load_truth(field_walk_lidar.mcap)
    p = truth["person"]
    person = Person(tuple(p["start_xy"]), p["speed_mps"], p["t0_s"], p["stop_x"], p["stride_m"], p["swing_deg"])
    model = get_model(truth["lidar"]["model"])
    packets, stamps = lidar_packets(field_walk_lidar.mcap)
    pts, _ = decode_packets(packets, model, stamps * 1e-9)
    t = pts.time - EPOCH_US * 1e-6
    poses = make_trajectory("walk", truth["duration_s"]).poses(t)
    world = np.einsum("nij,nj->ni", poses[:, :3, :3], pts.xyz.astype(np.float64)) + poses[:, :3, 3]
    x, _, _ = person.position(t)
    near = np.abs(world[:, 0] - x) < 1.0
    d = np.full(len(t), np.inf)
    d[near] = person.distance(world[near], t[near])
    on = np.abs(d) < 0.08
    assert on.sum() > 30, on.sum()
    assert pts.intensity[on].max() > 100
    np.testing.assert_allclose(arrays["person_xy"][:, 0], person.position(arrays["person_t"])[0])
