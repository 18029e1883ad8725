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
        assert yaml.safe_load(meta["rig"])["lidar"]["model"] == "Puck Hi-Res"
        logs = [m.log_time_ns for m in r.messages()]
        assert logs == sorted(logs)


def test_truth_and_nominal_rig(light):
    truth = yaml.safe_load(light.truth_yaml.read_text())
    nominal = yaml.safe_load(light.rig_yaml.read_text())
    assert nominal["fusion"] == {"sync_window_s": 0.016, "blur_threshold": 150.0, "dark_threshold": 0.12}
    assert [c["name"] for c in nominal["cameras"]] == ["cam_front", "cam_left", "cam_back", "cam_right"]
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
    """`true_colour` (nearest surface, found by a closest-point query) gives the sRGB of the albedo a ray cast
    finds at the same point, and the albedo is the material's own texture there: three independent routes."""
    from calib.camera import srgb_encode
    from recorder.sim import textures
    from recorder.sim.scene import MATERIALS

    scene = build_scene(0)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.array([0.1, 0.2, 1.2])
    hits = scene.cast(o.astype(np.float32), d.astype(np.float32))
    ok = np.isfinite(hits.t)
    p = (o + hits.t[:, None] * d)[ok]
    prim = hits.prim[ok]
    off_surface = p - 0.003 * hits.normal[ok] * np.sign(np.einsum("ij,ij->i", hits.normal[ok], d[ok]))[:, None]
    colour = scene.true_colour(off_surface)  # 3 mm in front of the surface: the closest point is the hit point
    expected = srgb_encode(scene.albedo(p, prim))
    close = np.abs(colour - expected).max(1) < 2e-3
    assert close.mean() > 0.99, close.mean()  # the rest lie within 3 mm of an edge
    # the albedo on a wall triangle is the wall texture evaluated at the point's (u, v) on that wall
    walls = np.flatnonzero(np.abs(hits.normal[ok][:, 0]) > 0.99)
    mat = scene.tri_material[prim[walls]]
    wall = walls[mat == mat[0]]
    material = MATERIALS[int(mat[0])]
    off = scene.tri_offset[prim[wall]]
    u, v = p[wall, 1] + off[:, 0], p[wall, 2] + off[:, 1]
    direct = textures.PATTERNS[material.pattern](scene.noise, u.astype(np.float32), v.astype(np.float32),
                                                 np.asarray(material.albedo, np.float32))
    np.testing.assert_allclose(colour[wall], srgb_encode(np.clip(direct, 0, 1)), atol=0.02)
    assert len(wall) > 100
    ids = scene.object_id(hits.prim)
    assert set(np.unique(ids)) >= {0}
    assert len(scene.objects) >= 6 and len({o.kind for o in scene.objects}) >= 5


def test_rig_files_go_through_calib_rig(light):
    """The nominal rig beside a recording and in its metadata is calib.rig's, loads, and refers to the
    simulator's cameras; the truth keeps only what the simulator knows on top of the rig."""
    from calib.rig import load_rig, parse_rig, rig_to_dict
    from recorder.sim import default_rig

    nominal = load_rig(light.rig_yaml)
    assert [c.source for c in nominal.cameras] == [f"sim:{c.name}" for c in nominal.cameras]
    with RecordingReader(light.mcap) as r:
        assert rig_to_dict(parse_rig(r.metadata()["litmap"]["rig"])) == rig_to_dict(nominal)
    truth = default_rig(3)
    for cam, cam_truth in zip(truth.rig.cameras, truth.cameras):
        assert cam_truth.camera is cam  # refers to the rig's camera, not a copy of it
    assert truth.with_cameras(("cam_back",)).camera("cam_back").camera is truth.rig.camera("cam_back")
