"""The field profile's LiDAR, measured on decoded packets: dropouts, per-laser biases, the walking person."""

from __future__ import annotations

import numpy as np

from recorder.recording import RecordingReader
from recorder.sim import build_scene, load_truth, make_trajectory
from recorder.sim.lidar import LidarSim, channel_azimuths
from recorder.sim.person import Person
from recorder.sim.profile import get_profile, with_changes
from recorder.sim.record import EPOCH_US
from recorder.sim.rig import default_rig
from recorder.velodyne import beam_geometry, decode_packets, get_model


def _packets(path):
    with RecordingReader(path) as r:
        return r.velodyne_packets()


def _profile(truth):
    """The profile a recording was made with (its truth records every knob)."""
    prof = get_profile(truth["profile"]["name"])
    return with_changes(prof, **{k: v for k, v in truth["profile"].items() if k != "name"})


def _firings(path):
    """Every firing slot of the recording: laser, channel azimuth, returned distance (0: none)."""
    truth, _ = load_truth(path)
    model = get_model(truth["lidar"]["model"])
    packets, stamps = _packets(path)
    blocks = packets[:, :1200].reshape(-1, 12, 100)
    block_az = blocks[:, :, 2].astype(np.int64) | (blocks[:, :, 3].astype(np.int64) << 8)
    az = channel_azimuths(model, block_az, dual=False)
    laser = np.broadcast_to(model.laser_of_channel[None, None, :], az.shape)
    slots = blocks[:, :, 4:].reshape(-1, 12, 32, 3)
    raw = slots[..., 0].astype(np.int64) | (slots[..., 1].astype(np.int64) << 8)
    return truth, model, az, laser, raw * model.distance_resolution_m, slots[..., 2]


def _cast_firings(truth, model, az, laser):
    """True hit distance, and the surface's own reflectivity and incidence cosine, of each firing."""
    scene = build_scene(truth["scene"]["seed"], _profile(truth))
    pose = make_trajectory(truth["scenario"], truth["duration_s"]).poses(0.0)  # eval: still
    rig = default_rig(truth["seed"], profile=_profile(truth))
    sim = LidarSim(scene, rig.rig.lidar, rig.lidar, truth["seed"], EPOCH_US)
    origin, direction = beam_geometry(model, az, laser)
    hits, o, d = sim._cast(pose, origin, direction)
    t = np.where(np.isfinite(hits.t), hits.t, 0.0)
    _, surface, cos = sim._shade(t, hits.prim, hits.normal, d, o + t[..., None] * d, physical=True)
    return hits, surface, cos, rig.lidar.field


def test_dropouts_rise_with_range_and_fall_with_reflectivity(field_lidar_flat):
    """The share of firings without a return, binned by the true range and by the surface's reflectivity,
    rises with range and falls with reflectivity, and matches the sensor's configured detection model."""
    truth, model, az, laser, dist, _ = _firings(field_lidar_flat.mcap)
    hits, surface, cos, field = _cast_firings(truth, model, az, laser)
    hit = np.isfinite(hits.t)
    dropped = (dist == 0) & hit
    t = np.where(hit, hits.t, 0.0)
    expected = field.detect_probability(surface, cos, np.maximum(t, 0.1))
    shares, predicted = [], []
    for lo, hi in ((1, 4), (4, 8), (8, 12), (12, 20)):
        sel = hit & (t >= lo) & (t < hi)
        assert sel.sum() > 2000, (lo, hi, sel.sum())
        shares.append(dropped[sel].mean())
        predicted.append(1 - expected[sel].mean())
        sigma = np.sqrt(predicted[-1] * (1 - predicted[-1]) / sel.sum())
        assert abs(shares[-1] - predicted[-1]) < 0.01 + 4 * sigma, (lo, hi, shares[-1], predicted[-1])
    assert np.all(np.diff(shares) > 0), shares
    assert shares[0] < 0.02 and shares[-1] > 0.1, shares
    band = hit & (t >= 4) & (t < 12)
    by_refl = []
    for lo, hi in ((0, 22), (22, 34), (34, 300)):
        sel = band & (surface >= lo) & (surface < hi)
        assert sel.sum() > 1000, (lo, hi, sel.sum())
        by_refl.append(dropped[sel].mean())
    assert np.all(np.diff(by_refl) < 0), by_refl
    # the ideal profile returned every one of these firings
    assert hit.mean() > 0.999


def test_each_lasers_range_offset_recovered_from_flat_walls(field_lidar_flat):
    """Decoded ranges minus the true ranges to the flat walls, per laser: the median is that laser's range
    offset in the truth to 5 mm (the offsets themselves are centimetres)."""
    truth, arrays = load_truth(field_lidar_flat.mcap)
    model = get_model(truth["lidar"]["model"])
    packets, stamps = _packets(field_lidar_flat.mcap)
    pts, _ = decode_packets(packets, model, stamps * 1e-9)
    hits, surface, cos, field = _cast_firings(truth, model, pts.azimuth, pts.laser)
    wall = np.isfinite(hits.t) & (np.abs(hits.normal[:, 2]) < 0.05) & (cos > 0.3) & (hits.t > 1.0)
    residual = pts.distance - hits.t
    true_offsets = arrays["laser_range_offset_m"]
    assert np.ptp(true_offsets) > 0.04  # a few centimetres between lasers
    for laser in range(model.num_lasers):
        sel = wall & (pts.laser == laser) & (np.abs(residual) < 0.3)
        assert sel.sum() > 300, (laser, sel.sum())
        recovered = np.median(residual[sel])
        assert abs(recovered - true_offsets[laser]) < 0.005, (laser, recovered, true_offsets[laser])


def test_per_laser_intensity_gains(field_lidar_flat):
    """Each laser's median intensity on the end walls follows its gain in the truth (no longer 22-24 for all)."""
    truth, arrays = load_truth(field_lidar_flat.mcap)
    model = get_model(truth["lidar"]["model"])
    packets, stamps = _packets(field_lidar_flat.mcap)
    pts, _ = decode_packets(packets, model, stamps * 1e-9)
    gains = arrays["laser_intensity_gain"]
    medians = np.array([np.median(pts.intensity[pts.laser == k]) for k in range(model.num_lasers)])
    assert np.ptp(medians) > 5
    assert np.corrcoef(gains, medians / np.median(medians))[0, 1] > 0.5


def test_mixed_pixels_and_dust(field_lidar_flat):
    """Some returns lie between a foreground edge and the wall behind (mixed pixels), a few float in the air
    near the sensor (dust): points far from every surface, which the ideal profile never makes."""
    truth, _ = load_truth(field_lidar_flat.mcap)
    model = get_model(truth["lidar"]["model"])
    packets, stamps = _packets(field_lidar_flat.mcap)
    pts, _ = decode_packets(packets, model, stamps * 1e-9)
    scene = build_scene(truth["scene"]["seed"], _profile(truth))
    pose = make_trajectory("eval").poses(0.0)
    world = pts.xyz.astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]
    off = scene.distance(world)
    floating = (off > 0.15) & (pts.distance < 3.0)
    between = (off > 0.15) & (pts.distance >= 3.0)
    assert 0.00005 < floating.mean() < 0.002, floating.mean()
    assert between.sum() > 20


def test_walking_person_in_the_scans(field_walk_lidar):
    """The walk's person is in the LiDAR data: points on their surface at each firing's time, and their vest's
    retro-reflective bands return intensities above 100."""
    truth, arrays = load_truth(field_walk_lidar.mcap)
    assert "person" in truth
    p = truth["person"]
    person = Person(tuple(p["start_xy"]), p["speed_mps"], p["t0_s"], p["stop_x"], p["stride_m"], p["swing_deg"])
    model = get_model(truth["lidar"]["model"])
    packets, stamps = _packets(field_walk_lidar.mcap)
    pts, _ = decode_packets(packets, model, stamps * 1e-9)
    t = pts.time - EPOCH_US * 1e-6
    traj = make_trajectory("walk", truth["duration_s"])
    poses = traj.poses(t)
    world = np.einsum("nij,nj->ni", poses[:, :3, :3], pts.xyz.astype(np.float64)) + poses[:, :3, 3]
    x, _, _ = person.position(t)
    near = np.abs(world[:, 0] - x) < 1.0
    d = np.full(len(t), np.inf)
    d[near] = person.distance(world[near], t[near])
    on = np.abs(d) < 0.08
    assert on.sum() > 30, on.sum()
    assert pts.intensity[on].max() > 100
    np.testing.assert_allclose(arrays["person_xy"][:, 0], person.position(arrays["person_t"])[0])
