"""The field profile's scene, rig and recordings: geometry, lamps, the nominal rig's error, kernels against
their references, determinism, the command line."""

from __future__ import annotations

import cv2
import numpy as np
import yaml
from click.testing import CliRunner

from recorder.recording import RecordingReader
from recorder.sim import CameraSim, build_scene, default_rig, load_truth, make_trajectory, simulate
from recorder.sim.command import sim
from recorder.sim.isp import SensorFrame, apply_lut, noise_bank, sensor_maps, sensor_raw
from recorder.sim.person import PERSON_ID, Person
from recorder.sim.profile import FIELD, IDEAL, with_changes
from recorder.sim.scene import MATERIAL_INDEX
from recorder.sim.warp import CELL_PX, WarpRenderer


def test_field_scene_geometry():
    """Rough walls (centimetres of relief around the nominal plane), an arched vault with the crown at 3 m,
    clutter against the walls, glowing lamp diffusers, and the ideal scene's objects where they were."""
    ideal, field = build_scene(0), build_scene(0, FIELD)
    assert [o.centre for o in ideal.objects] == [o.centre for o in field.objects[:len(ideal.objects)]]
    kinds = {o.kind for o in field.objects}
    assert {"pipe", "cable", "rock_pile"} <= kinds
    rng = np.random.default_rng(0)
    # the north wall of the east arm (y = 1.2) below the springing line: relief of a few cm
    x = rng.uniform(3, 15, 4000)
    z = rng.uniform(0.3, 1.3, 4000)
    hits = field.cast(np.stack([x, np.zeros_like(x), z], 1).astype(np.float32),
                      np.tile(np.array([0, 1, 0], np.float32), (4000, 1)))
    wall = hits.t[hits.t > 0.9]  # pipes and brackets are nearer
    assert 0.005 < np.std(wall) < 0.04 and abs(np.median(wall) - 1.2) < 0.02
    ideal_hits = ideal.cast(np.stack([x, np.zeros_like(x), z], 1).astype(np.float32),
                            np.tile(np.array([0, 1, 0], np.float32), (4000, 1)))
    assert np.std(ideal_hits.t) < 1e-4
    # the vault: 3 m at the crown, lower towards the walls
    up = field.cast(np.array([[5.0, y, 1.0] for y in (0.0, 0.8)], np.float32), np.array([[0, 0, 1.0]] * 2, np.float32))
    assert abs(up.t[0] + 1.0 - 3.0) < 0.06 and up.t[1] + 1.0 < 2.8
    # lamps glow: their diffusers' vertices carry far more light than anything they light
    light = field.lighting.bake(field)
    glow = field.emissive_vertices()
    assert glow.any() and light[glow].min() > 20 * np.percentile(light[~glow], 99)
    assert (field.tri_material == MATERIAL_INDEX["lamp"]).any()


def test_fixture_shadows_and_reference_illuminance():
    """The baked light on the floor under an object is darker than beside it; the reference illuminance
    (the floor around the crossing, unshadowed) is 1 by construction."""
    from calib.camera import LUMA
    from recorder.sim.lighting import reference_points

    scene = build_scene(3, FIELD)
    light = scene.lighting
    ref = reference_points()
    e = light.fixture_irradiance(None, ref, np.tile([0.0, 0.0, 1.0], (len(ref), 1))) @ LUMA
    assert abs(e.mean() - 1) < 1e-9
    box = scene.objects[0]
    cx, cy = box.centre[:2]
    # around the box at floor level: some directions are in its shadow, others are not
    a, r = np.meshgrid(np.linspace(0, 2 * np.pi, 72, endpoint=False), (0.5, 1.0, 1.5))
    a, r = a.ravel(), r.ravel()
    pts = np.stack([cx + r * np.cos(a), cy + r * np.sin(a), np.full_like(a, 0.01)], 1)
    up = np.tile([0.0, 0.0, 1.0], (len(a), 1))
    shadowed = light.fixture_irradiance(scene, pts, up) @ LUMA
    free = light.fixture_irradiance(None, pts, up) @ LUMA
    assert np.min(shadowed / free) < 0.7 and np.max(shadowed / free) > 0.95


def test_hand_measured_nominal_rig(field_light, light):
    """The field profile's nominal rig is several degrees and centimetres from the truth, as a hand-measured
    one is; the ideal profile's is the design drawing, a fraction of a degree and a few mm off."""
    field_err = yaml.safe_load(field_light.truth_yaml.read_text())["nominal_error"]
    ideal_err = yaml.safe_load(light.truth_yaml.read_text())["nominal_error"]
    for name in field_err:
        assert 2.0 <= field_err[name]["rotation_deg"] <= 5.5, field_err[name]
        assert 15 <= field_err[name]["translation_mm"] <= 55, field_err[name]
        assert ideal_err[name]["rotation_deg"] < 1.0 and ideal_err[name]["translation_mm"] < 10
    assert default_rig(3).rig.camera("cam_front").T_cam_lidar.tobytes() == \
        default_rig(3, profile=FIELD).rig.camera("cam_front").T_cam_lidar.tobytes()  # the same true rig


def test_person_drawn_where_they_walk():
    """At 5 s into the walk the person stands out in the front camera's render, where their torso projects."""
    scene, rig = build_scene(1, FIELD), default_rig(1, profile=FIELD)
    person = Person()
    cam = CameraSim(rig.camera("cam_front"), scene, person)
    pose = make_trajectory("walk").poses(5.0)
    r = cam.render(pose, t=5.0)
    mask = r.object_id == PERSON_ID
    assert mask.sum() > 200
    x, y, _ = person.position(np.array([5.0]))
    centre = np.array([[x[0], y[0], 1.2]])
    inv = np.linalg.inv(cam.world_T_cam(pose))
    from calib.camera import project

    c = cam.camera
    uv = project(centre @ inv[:3, :3].T + inv[:3, 3], c.K, c.D, c.model)[0]
    assert mask[int(uv[1]) - 2:int(uv[1]) + 3, int(uv[0]) - 2:int(uv[0]) + 3].all()
    # the capsules against a brute-force march along one ray through the torso
    o = cam.world_T_cam(pose)[:3, 3]
    d = (centre[0] - o) / np.linalg.norm(centre[0] - o)
    t, _, part = person.intersect(o, d[None], 5.0)
    s = np.linspace(0, t[0] + 0.5, 20000)
    inside = person.distance(o + s[:, None] * d, np.full(len(s), 5.0)) < 0
    assert abs(s[np.argmax(inside)] - t[0]) < 1e-3 and part[0] == 2
    # the numba intersection against the numpy reference, rays at one time and at their own times
    from dataclasses import replace

    rng = np.random.default_rng(0)
    dirs = d + rng.normal(0, 0.03, (20000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    for times in (5.0, rng.uniform(4.9, 5.1, len(dirs))):
        a, b = person.intersect(o, dirs, times), replace(person, kernel=False).intersect(o, dirs, times)
        hit = np.isfinite(b[0])
        assert hit.sum() > 1000 and np.array_equal(np.isfinite(a[0]), hit) and np.array_equal(a[2], b[2])
        np.testing.assert_allclose(a[0][hit], b[0][hit], atol=1e-9)
        np.testing.assert_allclose(a[1][hit], b[1][hit], atol=1e-9)


def test_sensor_kernel_matches_numpy_reference():
    truth = default_rig(0, profile=FIELD).camera("cam_back")
    maps = sensor_maps(truth, 0, 2)
    bank = noise_bank(0, 2)
    rng = np.random.default_rng(1)
    h, w = truth.camera.height, truth.camera.width
    linear = (rng.random((h, w, 3)) * 1.5).astype(np.float32)
    share = rng.random((h, w)).astype(np.float32)
    fr = SensorFrame(3000.0, 0.9, 64.0, 7000.0, 2.2, 4095, (1 + 0.1 * rng.standard_normal(h)).astype(np.float32),
                     rng.standard_normal(h).astype(np.float32), (5, 17, 900, 1400))
    args = (linear, share, np.asarray(truth.field.mixing), maps, maps.dark_e(0.05), bank, fr)
    a = sensor_raw(*args, backend="numba")
    b = sensor_raw(*args, backend="numpy")
    assert np.array_equal(a, b)
    assert a.max() == 4095 and a.min() < 100  # saturation and darks both exercised
    from recorder.sim.isp_kernels import lut_kernel

    bgr = cv2.cvtColor(a, cv2.COLOR_BayerRGGB2BGR)
    lut = rng.integers(0, 256, (3, 4096)).astype(np.uint8)
    assert np.array_equal(lut_kernel(bgr, lut), apply_lut(bgr, lut))


def test_upsampling_kernels_match_remap():
    """The field cameras' cell-wise bilinear upsampling gives what cv2.remap of the coarse grid gives."""
    from recorder.sim.warp_kernels import block_bilinear, grid_bilinear

    rig = default_rig(0)
    c = rig.camera("cam_left").camera
    wr = WarpRenderer(c.width, c.height, c.K, np.asarray(c.D), CameraSim(rig.camera("cam_left"), build_scene(0)).rays,
                      build_scene(0))
    rng = np.random.default_rng(0)
    grid = rng.random((3,) + wr.grid_shape).astype(np.float32) * 10
    ours = grid_bilinear(grid, CELL_PX, c.height, c.width)
    for k in range(3):
        ref = cv2.remap(grid[k], *wr.grid_maps, cv2.INTER_LINEAR)
        np.testing.assert_allclose(ours[k], ref, atol=1e-4, rtol=1e-5)
    ch, cw = wr.cells
    blocks = (rng.random((2 * ch, 2 * cw)) * 100).astype(np.float32)
    np.testing.assert_allclose(block_bilinear(blocks, CELL_PX, c.height, c.width),
                               cv2.remap(blocks, *wr.block_maps, cv2.INTER_LINEAR), atol=1e-3, rtol=1e-5)


def test_motion_blur_kernels_match_the_remap_chain():
    """A field camera's motion-blur passes give what the ideal cameras' cv2.remap chain gives: copies at the
    rolling-shutter and moved base, then rounds averaging the image with itself moved on (OpenCV rounds its
    sample positions to 1/32 px, hence the tolerance on a smooth image)."""
    from recorder.sim.warp_kernels import motion_copies, motion_round

    h, w = 90, 160
    rng = np.random.default_rng(4)
    img = cv2.GaussianBlur(rng.random((h, w, 3)).astype(np.float32), (0, 0), 3.0) * 4
    up = np.stack([np.full((h, w), 9.0), np.full((h, w), -3.0), rng.normal(0, 2, (h, w)), rng.normal(0, 2, (h, w)),
                   np.full((h, w), 40.0), np.full((h, w), -2.5)]).astype(np.float32)  # flow, rolling, moved
    px, py = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    row = (np.arange(h, dtype=np.float32) / np.float32(h - 1) - np.float32(0.5))[:, None]
    bx, by = px - up[2] * row - up[4], py - up[3] * row - up[5]
    coeffs = np.array([-0.4, 0.1], np.float32)

    def remap(src, mx, my):
        return cv2.remap(src, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    ref = np.mean([remap(img, bx + a * up[0], by + a * up[1]) for a in coeffs], axis=0)
    ours = motion_copies(img, up, 2, 4, coeffs, np.empty_like(img))
    np.testing.assert_allclose(ours, ref, atol=2e-3)
    assert np.abs(ours - img).max() > 0.1  # it moved the image
    ref2 = cv2.addWeighted(ref, 0.5, remap(ref, px + 0.25 * up[0], py + 0.25 * up[1]), 0.5, 0.0)
    np.testing.assert_allclose(motion_round(ours, up, np.float32(0.25), np.empty_like(img)), ref2, atol=2e-3)
    np.testing.assert_allclose(motion_copies(img, up, -1, -1, np.zeros(1, np.float32), np.empty_like(img)), img,
                               atol=1e-6)  # no base, no motion: the image itself


def test_texture_kernel_matches_opencv_lookup():
    """The field scenes' numba value noise gives the ideal scenes' OpenCV lookup, to a hair."""
    from recorder.sim.textures import NoiseTables

    ref, fast = NoiseTables(2), NoiseTables(2, fast=True)
    rng = np.random.default_rng(3)
    u, v = (rng.uniform(-300, 300, 50000).astype(np.float32) for _ in range(2))
    for cell in (1.3, 0.05, 0.004):
        np.testing.assert_allclose(fast.value(u, v, cell, 5), ref.value(u, v, cell, 5), atol=1e-4)
    np.testing.assert_allclose(fast.fbm(u, v, (0.9, 0.3, 0.1), 6), ref.fbm(u, v, (0.9, 0.3, 0.1), 6), atol=1e-4)


def test_moved_render_stands_in_for_the_next_frames():
    """A moving webcam's render at t, moved on by the image motion to t + 2/30 s (the furthest a render serves:
    `reuse.REUSE_MAX_M` at walking speed), looks like the render at that time itself, for a camera looking
    sideways; for one looking along the travel (depth steps, where the coarse motion errs at the outlines) the
    second frame adds little to the first one's error. Moving the frame at t itself on (its motion blur kept,
    `move_exposure`: what the webcams do while the motion stays steady) errs as little and keeps the fresh
    frame's sharpness (variance of the Laplacian) about as well."""
    from recorder.sim.reuse import REUSE_MAX_M

    scene, rig = build_scene(1, FIELD), default_rig(1, profile=FIELD)
    traj = make_trajectory("walk")
    t0, e = 5.0, 0.02
    assert np.linalg.norm(traj.poses(t0 + 2 / 30)[:3, 3] - traj.poses(t0)[:3, 3]) <= REUSE_MAX_M

    def grey(x):
        return cv2.GaussianBlur(x.mean(2), (0, 0), 2)[40:-40, 40:-40]

    def sharpness(x):
        return float(cv2.Laplacian(x.mean(2), cv2.CV_32F)[40:-40, 40:-40].var())

    for name in ("cam_left", "cam_front", "cam_back"):
        cam, ro = CameraSim(rig.camera(name), scene), rig.camera(name).field.readout_s
        mid = cam.render_moving(traj.poses(t0), t0)
        first = cam.render_exposure(traj, t0, e, mid, ro)
        errs, errs_on, sharp, sharp_on = [], [], [], []
        for t1 in (t0 + 1 / 30, t0 + 2 / 30):
            moved = cam.render_exposure(traj, t1, e, mid, ro, mid_t=t0).linear
            on = cam.move_exposure(first, traj.poses(t0), traj.poses(t1)).linear
            fresh = cam.render_exposure(traj, t1, e, cam.render_moving(traj.poses(t1), t1), ro).linear
            errs.append(np.mean(np.abs(grey(moved) - grey(fresh))))
            errs_on.append(np.mean(np.abs(grey(on) - grey(fresh))))
            sharp.append(sharpness(moved) / sharpness(fresh))
            sharp_on.append(sharpness(on) / sharpness(fresh))
        lag = np.mean(np.abs(grey(cam.render_exposure(traj, t1, e, mid, ro).linear) - grey(fresh)))  # not moved on
        print(f"{name}: moved on {errs[0]:.4f} after one frame, {errs[1]:.4f} after two; not moved {lag:.4f} "
              f"(mean {np.mean(grey(fresh)):.3f}); the frame moved on {errs_on[0]:.4f}, {errs_on[1]:.4f}; "
              f"sharpness / fresh {sharp[0]:.2f}, {sharp[1]:.2f}; the frame moved on {sharp_on[0]:.2f}, "
              f"{sharp_on[1]:.2f}")
        assert errs[1] < 0.3 * lag, (name, errs, lag)
        if name == "cam_front":
            assert errs[1] < 1.5 * errs[0], (name, errs)
        else:
            assert errs[1] < 0.01 * np.mean(grey(fresh)) + 0.002, (name, errs)
        for k in range(2):
            assert errs_on[k] < 1.15 * errs[k] + 0.0003, (name, k, errs, errs_on)
            assert sharp_on[k] > 0.85 * sharp[k], (name, k, sharp, sharp_on)


def test_a_webcam_moves_its_frame_on_only_while_the_motion_is_steady():
    """`UvcCamera` moves its last frame on while the rig moves over the exposure as it did over that frame's
    (walking straight: two frames in three), not when the exposure doubles or the turn starts."""
    from recorder.sim.reuse import same_motion
    from recorder.sim.uvc import UvcCamera

    scene, rig = build_scene(1, FIELD), default_rig(1, profile=FIELD)
    traj = make_trajectory("walk")
    cam = UvcCamera(CameraSim(rig.camera("cam_left"), scene), 1, 1, 480.0, 0)
    cam.next_t = 5.0
    frames = cam.frames_until(traj, 5.5)
    assert len(frames) >= 14 and cam.frames_moved_on >= 0.6 * len(frames) - 1, (len(frames), cam.frames_moved_on)
    readout = rig.camera("cam_left").field.readout_s
    assert same_motion(traj, 5.0, 0.02, 5.0 + 1 / 30, 0.02, readout)
    assert not same_motion(traj, 5.0, 0.02, 5.0 + 1 / 30, 0.04, readout)
    turn_starts = (14.0 - 0.8) / 0.9 + 0.75  # the arc begins at 13.2 m along the path (trajectory._walk)
    assert not same_motion(traj, turn_starts - 1 / 30, 0.02, turn_starts + 0.01, 0.02, readout)


def _payloads(path):
    with RecordingReader(path) as r:
        return [(m.topic, m.log_time_ns, bytes(m.data)) for m in r.messages()]


def test_field_same_seed_same_recording(tmp_path):
    """Same seed, same bytes (also when the cameras are rendered in this process instead of workers)."""
    kw = dict(duration=0.3, cameras=("cam_left",), profile=FIELD)
    a = simulate(tmp_path / "a.mcap", "calib", seed=5, **kw)
    b = simulate(tmp_path / "b.mcap", "calib", seed=5, workers=1, **kw)
    c = simulate(tmp_path / "c.mcap", "calib", seed=6, **kw)
    pa, pb, pc = _payloads(a.mcap), _payloads(b.mcap), _payloads(c.mcap)
    assert pa == pb
    assert a.truth_npz.read_bytes() == b.truth_npz.read_bytes()
    assert [p[2] for p in pa] != [p[2] for p in pc]
    assert any(t.endswith("/exposure") for t, _, _ in pa)


def test_cli_profile_and_cameras_none(tmp_path):
    out = tmp_path / "lidar.mcap"
    res = CliRunner().invoke(sim, [str(out), "--profile", "field", "--cameras", "none", "--duration", "0.2",
                                   "--tunnel", "irregular"])
    assert res.exit_code == 0, res.output
    with RecordingReader(out) as r:
        assert r.cameras() == [] and r.summary().topics["/velodyne_packets"].message_count == 2
    truth, _ = load_truth(out)
    assert truth["profile"]["scene"]["tunnel"] == "irregular" and truth["lidar"]["clock_offset_s"] == 0.35
    bad = CliRunner().invoke(sim, [str(tmp_path / "x.mcap"), "--cameras", "cam_left,cam_up"])
    assert bad.exit_code != 0 and "cam_up" in bad.output
    ideal_tunnel = CliRunner().invoke(sim, [str(tmp_path / "y.mcap"), "--tunnel", "arch"])
    assert ideal_tunnel.exit_code != 0


def test_ideal_profile_is_the_default():
    assert default_rig(0).profile == IDEAL and default_rig(0).cameras[0].field is None
    assert build_scene(0).lighting is None and build_scene(0).tri_surface is None
    assert with_changes(FIELD, scene={"relief_m": 0.0}).scene.relief_m == 0.0
