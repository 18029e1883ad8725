"""Simulated packets decode, with independent decoders, onto the scene's surfaces."""

from __future__ import annotations

import numpy as np
import velodyne_decoder as vd

from recorder.recording import RecordingReader
from recorder.sim import build_scene, load_truth, make_trajectory
from recorder.sim.record import EPOCH_US
from recorder.velodyne import beam_geometry, decode_packets, get_model


def _scans(path):
    with RecordingReader(path) as r:
        return [(p.copy(), s.copy()) for p, s, _ in r.velodyne_messages()]


def _vd_points(packets: np.ndarray, stamps_ns: np.ndarray, model) -> np.ndarray:
    dec = vd.ScanDecoder(vd.Config(model=model))
    vec = vd.PacketVector()
    for p, s in zip(packets, stamps_ns):
        vec.append(vd.VelodynePacket(float(s) * 1e-9, p.tobytes()))
    _, points = dec.decode(vec)
    return np.asarray(points)


def _range_residuals(path, truth):
    """Decoded distance minus the true range along the same beam, cast from the pose at the firing time."""
    model = get_model(truth["lidar"]["model"])
    scene = build_scene(truth["scene"]["seed"])
    traj = make_trajectory(truth["scenario"], truth["duration_s"])
    res = []
    for packets, stamps in _scans(path):
        pts, problems = decode_packets(packets, model, stamps * 1e-9, time_source="sensor")
        assert problems.count == 0
        origin, direction = beam_geometry(model, pts.azimuth, pts.laser)
        pose = traj.poses(pts.time - EPOCH_US * 1e-6)
        o = np.einsum("nij,nj->ni", pose[:, :3, :3], origin) + pose[:, :3, 3]
        d = np.einsum("nij,nj->ni", pose[:, :3, :3], direction)
        hits = scene.cast(o, d)
        res.append(pts.distance - hits.t)
    return np.concatenate(res)


def test_packet_rate_and_rotations(light):
    truth, arrays = load_truth(light.mcap)
    scans = _scans(light.mcap)
    assert len(scans) == light.rotations == 10
    n = sum(len(p) for p, _ in scans)
    assert abs(n - 1.0 / (12 * 2 * 55.296e-6)) < 2  # 753.5 packets/s
    stamps = np.concatenate([s for _, s in scans])
    assert np.all(np.diff(stamps) > 0)
    assert list(arrays["rotation_packets"]) == [len(p) for p, _ in scans]


def test_velodyne_decoder_points_land_on_surfaces(light):
    truth, arrays = load_truth(light.mcap)
    scene = build_scene(truth["scene"]["seed"])
    pose = arrays["trajectory_world_T_lidar"][0]  # the eval rig is stationary
    counts = []
    for (packets, stamps), expected in zip(_scans(light.mcap), arrays["rotation_returns"]):
        pts = _vd_points(packets, stamps, vd.Model.PuckHiRes)
        counts.append((len(pts), expected))
        xyz = np.stack([pts[:, 0], pts[:, 1], pts[:, 2]], 1).astype(np.float64)
        world = xyz @ pose[:3, :3].T + pose[:3, 3]
        dist = scene.distance(world)
        sigma = truth["lidar"]["range_noise_m"]
        assert np.sqrt(np.mean(dist ** 2)) < sigma  # distance to the surface ≤ range error
        assert np.mean(dist < 4 * sigma) > 0.999
    # every firing hits a wall inside the closed corridors, so the count is all firings of the rotation
    for got, expected in counts:
        assert got == expected
    assert all(abs(e - 75.35 * 384) < 400 for _, e in counts)


def test_range_residuals_match_configured_noise(light, walk_lidar):
    for rec in (light, walk_lidar):
        truth, _ = load_truth(rec.mcap)
        r = _range_residuals(rec.mcap, truth)
        sigma = truth["lidar"]["range_noise_m"]
        assert abs(np.mean(r)) < 0.002
        assert 0.9 * sigma < np.std(r) < 1.1 * sigma


def test_moving_rig_scans_are_skewed(walk_lidar):
    """Casting every firing from one pose would misplace points: the residuals prove per-firing poses."""
    truth, _ = load_truth(walk_lidar.mcap)
    model = get_model(truth["lidar"]["model"])
    scene = build_scene(truth["scene"]["seed"])
    traj = make_trajectory("walk", truth["duration_s"])
    packets, stamps = _scans(walk_lidar.mcap)[-1]
    pts, _ = decode_packets(packets, model, stamps * 1e-9, time_source="sensor")
    t = pts.time - EPOCH_US * 1e-6
    right = traj.poses(t)
    wrong = np.broadcast_to(traj.poses(float(t[0])), right.shape)
    xyz = pts.xyz.astype(np.float64)
    d_right = scene.distance(np.einsum("nij,nj->ni", right[:, :3, :3], xyz) + right[:, :3, 3])
    d_wrong = scene.distance(np.einsum("nij,nj->ni", wrong[:, :3, :3], xyz) + wrong[:, :3, 3])
    off_right, off_wrong = np.mean(d_right > 0.08), np.mean(d_wrong > 0.08)
    assert np.sqrt(np.mean(d_right ** 2)) < 0.02
    assert off_right < 0.001
    assert off_wrong > 0.004  # the end wall ahead moves by up to 9 cm during the rotation


def test_dual_return_packets(dual_lidar):
    truth, arrays = load_truth(dual_lidar.mcap)
    assert truth["lidar"]["return_mode"] == "dual"
    scans = _scans(dual_lidar.mcap)
    packets = np.concatenate([p for p, _ in scans])
    assert np.all(packets[:, 1204] == 0x39)
    assert abs(len(packets) / 0.5 - 2 * 753.5) < 4
    firings = len(packets) * 6 * 32
    pts, _ = decode_packets(packets, get_model("Puck Hi-Res"), None)
    assert len(pts) == arrays["rotation_returns"].sum()
    assert len(pts) > firings  # edges give second returns
    vd_total = sum(len(_vd_points(p, s, vd.Model.PuckHiRes)) for p, s in scans)
    assert vd_total == len(pts)
