"""The field profile's webcams, measured on recorded frames and stamps against their configured values.

Frames are brought back to linear signal with the truth's response and white balance, inverted here from
their formulas (out = gain · e^γ + offset, e = sRGB(awb · v)), so the checks do not reuse the simulator's
tables; the light a pixel should get is computed here from the truth's lamp list, with its own shadow rays.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calib.camera import project, srgb_decode
from recorder.recording import RecordingReader
from recorder.sim import CameraSim, build_scene, load_truth, make_trajectory
from recorder.sim.isp import sensor_maps, vignetting_map
from recorder.sim.profile import FIELD, get_profile, with_changes
from recorder.sim.rig import default_rig
from recorder.sim.uvc import UvcCamera

LUMA = np.array([0.2126, 0.7152, 0.0722])


def _profile(truth):
    prof = get_profile(truth["profile"]["name"])
    return with_changes(prof, **{k: v for k, v in truth["profile"].items() if k != "name"})


def _images(path, camera):
    with RecordingReader(path) as r:
        msgs = list(r.images(camera))
        exposures = list(r.exposures(camera))
    return msgs, exposures


def _decode(msg) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)


def linearise(bgr: np.ndarray, cam_truth, awb) -> np.ndarray:
    """(H, W, 3) RGB linear signal (fraction of full scale, before white balance) of a field frame."""
    r = cam_truth.response
    out = bgr[..., ::-1].astype(np.float64) / 255.0
    g, o, y = (np.asarray(a, np.float64) for a in (r.gain, r.offset, r.gamma))
    e = np.clip((out - o) / g, 1e-6, 1.0) ** (1 / y)
    return srgb_decode(e) / np.asarray(awb, np.float64)


def _smoothstep(e0, e1, x):
    u = np.clip((x - e0) / (e1 - e0), 0, 1)
    return u * u * (3 - 2 * u)


def expected_light(truth, scene, points, normals, world_T_lidar, shadows=True):
    """RGB illuminance (relative to the reference) at points, from the truth's lamps: this test's own model."""
    light = truth["lighting"]
    e = np.tile(np.asarray(light["ambient_rgb"]), (len(points), 1))
    n_s = light["shadow_samples"]

    def visible(p, target, dist):
        d = target - p
        r = np.linalg.norm(d, axis=1, keepdims=True)
        hits = scene.cast(p.astype(np.float32), (d / r).astype(np.float32))
        return ~(hits.t < dist - 0.03)

    for lamp in light["lamps"]:
        rgb = np.asarray(lamp["rgb"])
        if lamp["kind"] == "fixture":
            s = (np.arange(n_s) + 0.5) / n_s - 0.5
            samples = np.asarray(lamp["position"]) + s[:, None] * lamp["length_m"] * np.asarray(lamp["axis"])
            for q in samples:
                d = q - points
                r = np.linalg.norm(d, axis=1)
                g = np.maximum(np.einsum("ij,ij->i", normals, d) / r, 0) * np.maximum(d[:, 2] / r, 0) / r ** 2
                g *= lamp["intensity"] / n_s
                if shadows:
                    g *= visible(points + 0.01 * normals, q, r)
                e += g[:, None] * rgb
        else:
            prof = light["headlamp_profile"]
            o = world_T_lidar[:3, :3] @ np.asarray(lamp["position"]) + world_T_lidar[:3, 3]
            axis = world_T_lidar[:3, :3] @ np.asarray(lamp["axis"])
            d = o - points
            r = np.linalg.norm(d, axis=1)
            ang = np.degrees(np.arccos(np.clip(-(d @ axis) / r, -1, 1)))
            spot = (_smoothstep(prof["edge_deg"], prof["full_deg"], ang) * (1 - prof["spill"])
                    + prof["spill"] * _smoothstep(prof["spill_deg"], prof["edge_deg"], ang))
            g = lamp["intensity"] * spot * np.maximum(np.einsum("ij,ij->i", normals, d) / r, 0) / r ** 2
            if shadows:
                g *= visible(points + 0.01 * normals, o, r)
            e += g[:, None] * rgb
    return e


def _surface_pixels(cam: CameraSim, pose, step=3):
    """Every `step`-th pixel's surface point, facing normal, albedo and depth (exact ray cast)."""
    c = cam.camera
    w = cam.world_T_cam(pose)
    rays = cam.rays[::step, ::step]
    gh, gw = rays.shape[:2]
    d = rays.reshape(-1, 3) @ w[:3, :3].T
    hits = cam.scene.cast(w[:3, 3].astype(np.float32), d.astype(np.float32))
    ok = np.isfinite(hits.t)
    p = w[:3, 3] + np.where(ok, hits.t, 0)[:, None] * d
    n = hits.normal.astype(np.float64)
    n *= np.where(np.einsum("ij,ij->i", n, d) > 0, -1.0, 1.0)[:, None]
    v, u = np.mgrid[0:c.height:step, 0:c.width:step]
    return dict(u=u.ravel(), v=v.ravel(), ok=ok, p=p, n=n, t=hits.t, prim=hits.prim,
                albedo=cam.scene.albedo(p, hits.prim).astype(np.float64), obj=cam.scene.object_id(hits.prim),
                grid=(gh, gw))


def _measured_over_expected(path, camera, pick):
    """Median of measured / expected linear green signal over the pixel sets `pick` chooses, for the last
    recorded frame of a still rig (and the sets' median expected light, for scale)."""
    truth, arrays = load_truth(path)
    prof = _profile(truth)
    scene = build_scene(truth["scene"]["seed"], prof)
    cam_truth = default_rig(truth["seed"], profile=prof).camera(camera)
    pose = make_trajectory("eval").poses(0.0)
    cam = CameraSim(cam_truth, scene)
    px = _surface_pixels(cam, pose)
    msgs, exposures = _images(path, camera)
    k = len(msgs) - 1
    delivered = np.flatnonzero(arrays[f"{camera}/delivered"] == 1)
    awb = [arrays[f"{camera}/awb_{c}"][delivered[-1]] for c in "rgb"]
    lin = linearise(_decode(msgs[k]), cam_truth, awb)
    vign = vignetting_map(cam_truth.camera.width, cam_truth.camera.height, cam_truth.camera.K,
                          cam_truth.field.vignetting)
    sens = cam_truth.sensor.sensitivity * truth["lux"] * exposures[k].exposure_s * exposures[k].gain
    mix = np.asarray(cam_truth.field.mixing)
    out = []
    for sel, shadows in pick(px, cam):
        e = expected_light(truth, scene, px["p"][sel], px["n"][sel], pose, shadows)
        q = (px["albedo"][sel] * e) @ mix[1] * vign[px["v"][sel], px["u"][sel]] * sens
        m = lin[px["v"][sel], px["u"][sel], 1]
        keep = (q > 0.02) & (q < 0.8) & (m < 0.85)
        out.append((float(np.median(m[keep] / q[keep])), float(np.median(e[keep] @ LUMA)), int(keep.sum())))
    return out


def _interior(px, cam, margin=6):
    """Pixels well inside one surface (no depth step or other triangle within a few pixels)."""
    gh, gw = px["grid"]
    depth = np.where(px["ok"], px["t"], 0).reshape(gh, gw).astype(np.float32)
    rel = cv2.morphologyEx(depth, cv2.MORPH_GRADIENT, np.ones((margin, margin), np.uint8)) / np.maximum(depth, 1e-3)
    surf = cam.scene.plane_id(px["prim"]).reshape(gh, gw).astype(np.float32)
    same = cv2.morphologyEx(surf, cv2.MORPH_GRADIENT, np.ones((margin, margin), np.uint8)) == 0
    return ((rel < 0.05) & same).ravel() & px["ok"]


def test_brightness_falls_off_with_distance_as_configured(field_steady):
    """Wall pixels of the front and back cameras, split by the light the configured lamps give them (inverse
    square, cosine, shadows: this test's own model of the truth's lamp list) into the dimmest and brightest
    fifth: the light differs several times between them, and the measured signal follows it (measured /
    expected agree to 15 % between the two, and is near 1: --lux is honoured)."""
    truth, _ = load_truth(field_steady.mcap)
    pose = make_trajectory("eval").poses(0.0)
    sets = []
    for camera in ("cam_front", "cam_back"):
        def pick(px, cam):
            wall = _interior(px, cam) & (np.abs(px["n"][:, 2]) < 0.3) & (px["obj"] == 0) & (px["albedo"][:, 1] > 0.1)
            idx = np.flatnonzero(wall)
            e = expected_light(truth, cam.scene, px["p"][idx], px["n"][idx], pose) @ LUMA
            lo, hi = np.quantile(e, [0.1, 0.9])
            dim, bright = np.zeros(len(wall), bool), np.zeros(len(wall), bool)
            dim[idx[e < lo]], bright[idx[e > hi]] = True, True
            return [(bright, True), (dim, True)]

        sets.append(_measured_over_expected(field_steady.mcap, camera, pick))
    (bright, e_bright, n_bright), (dim, e_dim, n_dim) = (
        tuple(np.average([s[i][j] for s in sets], weights=[s[i][2] for s in sets]) if j < 2 else
              sum(s[i][2] for s in sets) for j in range(3)) for i in range(2))
    assert n_bright > 1000 and n_dim > 1000, (n_bright, n_dim)
    assert e_bright / e_dim > 2.5, (e_bright, e_dim)  # the light falls off
    assert abs(bright / dim - 1) < 0.15, (bright, dim)  # as configured
    assert 0.8 < bright < 1.2, bright  # and its level is the configured one (--lux at the reference)


def test_shadow_pixels_darker_than_lit_ones(field_steady):
    """Floor pixels behind objects (as the fixtures see them) are darker than lit floor around them, by what
    the lamps' geometry says: measured / expected (with shadows) agrees between the two sets, while measured
    / unshadowed expected is clearly lower in the shadows."""
    results = {}
    for camera in ("cam_front", "cam_back"):
        def pick(px, cam):
            floor = _interior(px, cam, 3) & (px["n"][:, 2] > 0.9) & (px["t"] < 7)
            idx = np.flatnonzero(floor)
            truth, _ = load_truth(field_steady.mcap)
            pose = make_trajectory("eval").poses(0.0)
            lit = expected_light(truth, cam.scene, px["p"][idx], px["n"][idx], pose, True) @ LUMA
            free = expected_light(truth, cam.scene, px["p"][idx], px["n"][idx], pose, False) @ LUMA
            ratio = np.zeros(len(floor))
            ratio[idx] = lit / free
            shadow = floor & (ratio < 0.8)
            sunny = floor & (ratio > 0.97)
            return [(shadow, True), (sunny, True), (shadow, False), (sunny, False)]

        results[camera] = _measured_over_expected(field_steady.mcap, camera, pick)
    shadow, sunny, shadow_free, sunny_free = (sum(r[i][j] * r[i][2] for r in results.values()) /
                                              sum(r[i][2] for r in results.values()) for i, j in
                                              ((0, 0), (1, 0), (2, 0), (3, 0)))
    counts = [sum(r[i][2] for r in results.values()) for i in range(2)]
    assert min(counts) > 300, counts
    assert abs(shadow / sunny - 1) < 0.2, (shadow, sunny)
    assert shadow_free / sunny_free < 0.85, (shadow_free, sunny_free)


def test_vignetting_corner_over_centre():
    """A uniform grey through a webcam (sensor noise, fixed pattern, ISP, JPEG): corner patches over the
    centre patch follow the configured falloff, and the corners read the configured corner/centre ratio."""
    scene = build_scene(0, FIELD)
    for cam_truth in default_rig(0, profile=FIELD).cameras:
        cam = UvcCamera(CameraSim(cam_truth, scene), 0, 0, 480.0, 0)
        c = cam_truth.camera
        linear = np.full((c.height, c.width, 3), 0.25, np.float32)
        raw, _ = cam.expose(linear, None, 0.0, 0.01, 1.0, np.random.default_rng(0))
        img = cam.develop(raw, np.ones(3), 1.0)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
        lin = linearise(cv2.imdecode(buf, cv2.IMREAD_COLOR), cam_truth, np.ones(3))[..., 1]
        cx, cy = c.K[0, 2], c.K[1, 2]
        r_max = max(np.hypot(cx - a, cy - b) for a in (0, c.width - 1) for b in (0, c.height - 1))
        centre = lin[int(cy) - 20:int(cy) + 20, int(cx) - 20:int(cx) + 20].mean()
        corner_share = []
        for y0, x0 in ((8, 8), (8, c.width - 24), (c.height - 24, 8), (c.height - 24, c.width - 24)):
            patch = lin[y0:y0 + 16, x0:x0 + 16].mean() / centre
            r2 = ((x0 + 7.5 - cx) ** 2 + (y0 + 7.5 - cy) ** 2) / r_max ** 2
            expected = 1 + (cam_truth.field.vignetting - 1) * r2
            assert abs(patch - expected) < 0.03, (c.name, patch, expected)
            corner_share.append((patch - 1) / r2 + 1)  # extrapolated to r = 1
        assert abs(np.mean(corner_share) - cam_truth.field.vignetting) < 0.03, (c.name, corner_share)


def test_frame_rate_drops_and_exposure_grows_in_the_dark(field_light, field_dark):
    """At 0.5 lx every webcam runs at its longest exposure and largest gain, and its frame rate drops to the
    highest rate it offers that holds that exposure; at 480 lx they run at 30 fps with short exposures."""
    truth, _ = load_truth(field_dark.mcap)
    rig = default_rig(truth["seed"], profile=_profile(truth))
    for cam_truth in rig.cameras:
        f = cam_truth.field
        expected_fps = max(r for r in f.frame_rates if 1 / r >= f.max_exposure_s - 1e-9)
        assert expected_fps < 30
        msgs, exposures = _images(field_dark.mcap, cam_truth.name)
        stamps = np.array([m.stamp_ns for m in msgs]) * 1e-9
        intervals = np.diff(stamps)
        fps = 1 / np.median(intervals)
        assert abs(fps - expected_fps) < 0.1 * expected_fps, (cam_truth.name, fps, expected_fps)
        assert all(abs(e.exposure_s - f.max_exposure_s) < 1e-6 and e.gain == f.max_gain for e in exposures)
        lit_msgs, lit_exp = _images(field_light.mcap, cam_truth.name)
        lit_fps = 1 / np.median(np.diff([m.stamp_ns * 1e-9 for m in lit_msgs]))
        assert abs(lit_fps - 30) < 3, (cam_truth.name, lit_fps)
        assert max(e.exposure_s for e in lit_exp) < 1 / 30 and max(e.exposure_s for e in lit_exp) < f.max_exposure_s / 2


def test_dark_frames_are_mostly_black_with_lit_patches(field_dark):
    """A 0.5 lx frame is not a dark copy of a lit one: most pixels are near black, a few lamps saturate."""
    for camera in ("cam_front", "cam_back"):
        msgs, _ = _images(field_dark.mcap, camera)
        grey = cv2.cvtColor(_decode(msgs[-1]), cv2.COLOR_BGR2GRAY)
        assert np.mean(grey < 40) > 0.5, camera
        assert np.mean(grey > 200) > 0.0002, camera  # lamps and what they light


def test_stamp_latency_drops_and_repeats_match(field_timing):
    """Stamps minus capture times average the camera's configured latency bias; the frames missing from the
    recording are the dropped ones, at about the configured rate; repeats carry the frame before's bytes."""
    truth, arrays = load_truth(field_timing.mcap)
    cam_truth = default_rig(truth["seed"], profile=_profile(truth)).camera("cam_right")
    f = cam_truth.field
    msgs, _ = _images(field_timing.mcap, "cam_right")
    delivered = arrays["cam_right/delivered"]
    capture = arrays["cam_right/capture_t"]
    stamps = np.array([m.stamp_ns for m in msgs]) * 1e-9 - truth["epoch_ns"] * 1e-9
    assert len(msgs) == int(np.sum(delivered > 0))
    latency = stamps - capture[delivered > 0]
    assert abs(np.mean(latency) - f.latency_s) < 0.002, (np.mean(latency), f.latency_s)
    assert abs(np.std(latency) - f.jitter_s) < 0.4 * f.jitter_s
    # drops, from the recorded stamps alone: gaps of two or more frame intervals
    fps = arrays["cam_right/fps"][delivered > 0]
    gaps = np.rint(np.diff(stamps) * fps[1:]).astype(int) - 1
    measured_drops = int(np.sum(np.maximum(gaps, 0)))
    n = len(delivered)
    true_drops = int(np.sum(delivered == 0))
    assert measured_drops == true_drops
    assert abs(true_drops / n - f.drop_rate) < 3 * np.sqrt(f.drop_rate * (1 - f.drop_rate) / n) + 1 / n
    repeats = sum(a.data == b.data for a, b in zip(msgs, msgs[1:]))
    assert repeats == int(np.sum(delivered == 2)) > 0


def test_mains_flicker_bands_roll_through_frames(field_light):
    """With 50 Hz mains the fixtures' light ripples at 100 Hz and each row of the rolling shutter integrates
    it over its own exposure window: horizontal bands that move from frame to frame. Two frames' row profiles
    differ as the truth's flicker model (depth, phase, exposure, readout) says."""
    truth, arrays = load_truth(field_light.mcap)
    light = truth["lighting"]
    cam_truth = default_rig(truth["seed"], profile=_profile(truth)).camera("cam_back")  # faces away from the headlamp
    msgs, exposures = _images(field_light.mcap, "cam_back")
    delivered = np.flatnonzero(arrays["cam_back/delivered"] == 1)
    h = cam_truth.camera.height
    w = 2 * np.pi * 2 * light["mains_hz"]

    def profile(k):
        j = delivered[k]
        awb = [arrays[f"cam_back/awb_{c}"][j] for c in "rgb"]
        rows = np.median(linearise(_decode(msgs[k]), cam_truth, awb)[:, 200:1080, 1], axis=1)
        t_rows = arrays["cam_back/capture_t"][j] + (np.arange(h) / (h - 1) - 0.5) * cam_truth.field.readout_s
        x = w * exposures[k].exposure_s / 2
        model = 1 + light["flicker_depth"] * np.cos(w * t_rows + light["flicker_phase_rad"]) * np.sin(x) / x
        return rows / (exposures[k].exposure_s * exposures[k].gain), model

    (a, ma), (b, mb) = profile(0), profile(1)
    measured = cv2.GaussianBlur((a / b)[:, None], (1, 0), 4).ravel()[20:-20]
    expected = (ma / mb)[20:-20]
    assert np.ptp(expected) > 0.06  # the bands are there to see
    assert np.corrcoef(measured, expected)[0, 1] > 0.9
    slope = np.polyfit(expected - expected.mean(), measured - measured.mean(), 1)[0]
    assert 0.75 < slope < 1.25, slope  # the share of fixture light in this view is close to 1


def test_jpeg_quality_follows_the_bitrate(field_light):
    """JPEG quality is not fixed: each webcam's rate control moves it towards its bitrate budget."""
    truth, arrays = load_truth(field_light.mcap)
    rig = default_rig(truth["seed"], profile=_profile(truth))
    for cam_truth in rig.cameras:
        q = arrays[f"{cam_truth.name}/jpeg_quality"]
        msgs, _ = _images(field_light.mcap, cam_truth.name)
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
    cam_truth = default_rig(truth["seed"], profile=_profile(truth)).camera("cam_left")
    maps = sensor_maps(cam_truth, truth["seed"], 1)
    msgs, _ = _images(field_dark.mcap, "cam_left")
    frames = [cv2.cvtColor(_decode(m), cv2.COLOR_BGR2GRAY).astype(float) for m in msgs[:3]]
    hot = maps.hot_index[maps.hot_e_per_s > 1500]
    ys, xs = np.unravel_index(hot, frames[0].shape)
    for g in frames:
        local = cv2.medianBlur(g.astype(np.uint8), 5).astype(float)
        lift = (g - local)[ys, xs]
        assert np.median(lift) > 10, np.median(lift)


@pytest.mark.parametrize("camera", ["cam_front", "cam_left"])
def test_truth_agrees_with_the_data(field_light, camera):
    """LiDAR points (less the truth's per-laser offsets) projected with the true rig: their range matches the
    rendered depth at their pixel (median < 2 mm), and points at depth steps land on the frame's edges — which
    the hand-measured nominal rig misses."""
    from recorder.velodyne import beam_geometry, decode_packets, get_model

    truth, arrays = load_truth(field_light.mcap)
    prof = _profile(truth)
    scene = build_scene(truth["scene"]["seed"], prof)
    rig = default_rig(truth["seed"], profile=prof)
    cam_truth = rig.camera(camera)
    model = get_model(truth["lidar"]["model"])
    with RecordingReader(field_light.mcap) as r:
        packets, stamps = r.velodyne_packets()
    pts, _ = decode_packets(packets, model, stamps * 1e-9)
    origin, direction = beam_geometry(model, pts.azimuth, pts.laser)
    dist = pts.distance - arrays["laser_range_offset_m"][pts.laser]
    xyz = origin + dist[:, None] * direction
    pose = make_trajectory("eval").poses(0.0)
    render = CameraSim(cam_truth, scene).render(pose)
    c = cam_truth.camera

    def pixels(t_cam_lidar):
        pc = xyz @ t_cam_lidar[:3, :3].T + t_cam_lidar[:3, 3]
        front = pc[:, 2] > 0.3
        uv = np.full((len(pc), 2), -1.0)
        uv[front] = project(pc[front], c.K, c.D, c.model)
        inside = front & (uv[:, 0] > 2) & (uv[:, 0] < c.width - 3) & (uv[:, 1] > 2) & (uv[:, 1] < c.height - 3)
        return pc, uv, inside

    pc, uv, inside = pixels(c.T_cam_lidar)
    u0, v0 = np.floor(uv[inside]).astype(int).T
    fu, fv = uv[inside, 0] - u0, uv[inside, 1] - v0
    d = render.depth
    quad = np.stack([d[v0, u0], d[v0, u0 + 1], d[v0 + 1, u0], d[v0 + 1, u0 + 1]])
    smooth = np.ptp(quad, axis=0) < 0.03 * quad.min(0)
    depth = ((1 - fv) * ((1 - fu) * quad[0] + fu * quad[1]) + fv * ((1 - fu) * quad[2] + fu * quad[3]))
    diff = (np.linalg.norm(pc[inside], axis=1) - depth)[smooth]
    assert smooth.sum() > 3000
    assert abs(np.median(diff)) < 0.002, np.median(diff)
    # depth steps along each ring: the nearer point is on an object's outline
    msgs, _ = _images(field_light.mcap, camera)
    grey = cv2.GaussianBlur(cv2.cvtColor(_decode(msgs[-1]), cv2.COLOR_BGR2GRAY), (0, 0), 1.5)
    edges = cv2.Canny(grey, 40, 100)
    far_from_edge = cv2.distanceTransform(255 - edges, cv2.DIST_L2, 3)
    order = np.lexsort((pts.azimuth, pts.laser))
    step = np.diff(pts.distance[order])
    same_ring = np.diff(pts.laser[order].astype(int)) == 0
    jump = np.zeros(len(order), bool)
    jump[order[:-1][same_ring & (step > 0.5)]] = True  # this point is nearer than the next
    jump[order[1:][same_ring & (step < -0.5)]] = True

    def on_edges(t_cam_lidar, sel):
        _, uv_, inside_ = pixels(t_cam_lidar)
        k = sel & inside_
        return np.mean(far_from_edge[uv_[k, 1].astype(int), uv_[k, 0].astype(int)] <= 2.5), int(k.sum())

    hit, n = on_edges(c.T_cam_lidar, jump)
    base, _ = on_edges(c.T_cam_lidar, ~jump)
    nominal = {cam["name"]: np.array(cam["T_cam_lidar"]) for cam in
               __import__("yaml").safe_load(field_light.rig_yaml.read_text())["cameras"]}
    hit_nominal, _ = on_edges(nominal[camera], jump)
    assert n > 40, n
    assert hit > base + 0.25, (hit, base)
    assert hit_nominal < hit - 0.15, (hit_nominal, hit)
