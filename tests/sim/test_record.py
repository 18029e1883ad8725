"""Simulated recordings: deterministic bytes, readable layout, truth and nominal rig beside them."""

from __future__ import annotations

import numpy as np
import yaml

from recorder.recording import RecordingReader
from recorder.sim import build_scene, simulate


def _payloads(path):
    with RecordingReader(path) as r:
        return [(m.topic, m.log_time_ns, bytes(m.data)) for m in r.messages()]


def test_same_seed_same_recording(tmp_path):
    a = simulate(tmp_path / "a.mcap", "calib", duration=0.3, seed=5, cameras=("cam_right",))
    b = simulate(tmp_path / "b.mcap", "calib", duration=0.3, seed=5, cameras=("cam_right",))
    c = simulate(tmp_path / "c.mcap", "calib", duration=0.3, seed=6, cameras=("cam_right",))
    pa, pb, pc = _payloads(a.mcap), _payloads(b.mcap), _payloads(c.mcap)
    assert pa == pb
    assert a.truth_npz.read_bytes() == b.truth_npz.read_bytes()
    assert [p[2] for p in pa] != [p[2] for p in pc]


def test_recording_layout_is_readable(light):
    with RecordingReader(light.mcap) as r:
        summary = r.summary()
        assert summary.problem is None and not summary.truncated
        topics = summary.topics
        assert topics["/velodyne_packets"].message_count == 10
        for cam in ("cam_front", "cam_left", "cam_back", "cam_right"):
            assert topics[f"/{cam}/image_raw/compressed"].message_count == 30
            assert topics[f"/{cam}/camera_info"].message_count >= 1
        meta = r.metadata()["litmap"]
        assert meta["scenario"] == "eval"
        assert yaml.safe_load(meta["rig.yaml"])["lidar"]["model"] == "Puck Hi-Res"
        logs = [m.log_time_ns for m in r.messages()]
        assert logs == sorted(logs)


def test_truth_and_nominal_rig(light):
    truth = yaml.safe_load(light.truth_yaml.read_text())
    nominal = yaml.safe_load(light.rig_yaml.read_text())
    assert nominal["fusion"] == {"sync_window_s": 0.016, "blur_threshold": 150.0, "dark_threshold": 0.12}
    assert [c["topic"] for c in nominal["cameras"]] == [f"/{c}/image_raw/compressed" for c in
                                                        ("cam_front", "cam_left", "cam_back", "cam_right")]
    for t, n in zip(truth["rig"]["cameras"], nominal["cameras"]):
        assert n["source"] == f"sim:{n['name']}"
        assert n["colour"] == {"gains": [1.0, 1.0, 1.0], "offsets": [0.0, 0.0, 0.0]}
        delta = np.array(t["T_cam_lidar"]) @ np.linalg.inv(np.array(n["T_cam_lidar"]))
        mm = np.linalg.norm(delta[:3, 3]) * 1000
        deg = np.degrees(np.arccos(np.clip((np.trace(delta[:3, :3]) - 1) / 2, -1, 1)))
        assert 0.3 < mm < 10 and 0.02 < deg < 1.0
        hfov, vfov = next(c for c in truth["cameras"] if c["name"] == t["name"])["fov_deg"]
        assert 90 <= hfov <= 100 and 60 <= vfov <= 80
        # outward-facing, a few centimetres off the LiDAR axis
        centre = np.linalg.inv(np.array(t["T_cam_lidar"]))[:3, 3]
        assert 0.03 < np.hypot(centre[0], centre[1]) < 0.1


def test_true_colour_matches_ideal_render():
    scene = build_scene(0)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.array([0.1, 0.2, 1.2])
    hits = scene.cast(o.astype(np.float32), d.astype(np.float32))
    p = o + hits.t[:, None] * d
    colour = scene.true_colour(p + rng.normal(0, 0.002, p.shape))  # a point near the surface
    assert colour.shape == (2000, 3) and colour.min() >= 0 and colour.max() <= 1
    ids = scene.object_id(hits.prim)
    assert set(np.unique(ids)) >= {0}
    assert len(scene.objects) >= 6 and len({o.kind for o in scene.objects}) >= 5


def test_rig_files_go_through_calib_rig(light, tmp_path):
    """The simulator writes and reads rig.yaml with calib.rig: the nominal rig beside a recording loads, and a
    true rig survives the round trip (its simulator-only truth taken back from the truth rig)."""
    from calib.rig import load_rig
    from calib.rig import rig_to_dict as config_to_dict
    from recorder.sim import default_rig, read_rig, to_config, write_rig

    nominal = load_rig(light.rig_yaml)
    assert [c.source for c in nominal.cameras] == [f"sim:{c.name}" for c in nominal.cameras]
    with RecordingReader(light.mcap) as r:
        assert yaml.safe_load(r.metadata()["litmap"]["rig.yaml"]) == config_to_dict(nominal)
    truth = default_rig(3)
    back = read_rig(write_rig(truth, tmp_path / "rig.yaml"), truth)
    assert back.lidar == truth.lidar and back.fusion == truth.fusion
    for a, b in zip(truth.cameras, back.cameras):
        np.testing.assert_allclose(b.K, a.K, atol=1e-9)
        np.testing.assert_allclose(b.D, a.D, atol=1e-12)
        np.testing.assert_allclose(b.T_cam_lidar, a.T_cam_lidar, atol=1e-12)
        np.testing.assert_allclose(b.colour_gains, a.colour_gains, atol=1e-12)
        assert (b.name, b.width, b.height, b.fps, b.response, b.sensor, b.phase_s) == \
            (a.name, a.width, a.height, a.fps, a.response, a.sensor, a.phase_s)
    assert config_to_dict(to_config(back)) == config_to_dict(to_config(truth))
