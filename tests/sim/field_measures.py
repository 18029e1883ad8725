"""Measurements of the field profile on recorded data, shared by the tests (which assert on them) and the
simulator benchmark (which prints them beside the configured values).

Frames are brought back to linear signal with the truth's response and white balance, inverted here from
their formulas (out = gain · e^γ + offset, e = sRGB(awb · v)), so the checks do not reuse the simulator's
tables; the light a pixel should get is computed here from the truth's lamp list, with its own shadow rays;
LiDAR firings are re-cast here from the decoded azimuths.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import yaml

from calib.camera import LUMA, project, srgb_decode
from recorder.recording import RecordingReader
from recorder.sim import CameraSim, build_scene, load_truth, make_trajectory
from recorder.sim.isp import vignetting_map
from recorder.sim.lidar import LidarSim, channel_azimuths
from recorder.sim.profile import FIELD, profile_of
from recorder.sim.record import EPOCH_US
from recorder.sim.rig import default_rig
from recorder.sim.uvc import UvcCamera
from recorder.velodyne import beam_geometry, decode_packets, get_model


def images(path, camera):
    with RecordingReader(path) as r:
        return list(r.images(camera)), list(r.exposures(camera))


def decode(msg) -> np.ndarray:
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
    """RGB illuminance (relative to the reference) at points, from the truth's lamps: this module's own model."""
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


def surface_pixels(cam: CameraSim, pose, step=3):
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


def interior(px, cam, margin=6):
    """Pixels well inside one surface (no depth step or other surface within a few pixels)."""
    gh, gw = px["grid"]
    depth = np.where(px["ok"], px["t"], 0).reshape(gh, gw).astype(np.float32)
    rel = cv2.morphologyEx(depth, cv2.MORPH_GRADIENT, np.ones((margin, margin), np.uint8)) / np.maximum(depth, 1e-3)
    surf = cam.scene.plane_id(px["prim"]).reshape(gh, gw).astype(np.float32)
    same = cv2.morphologyEx(surf, cv2.MORPH_GRADIENT, np.ones((margin, margin), np.uint8)) == 0
    return ((rel < 0.05) & same).ravel() & px["ok"]


def measured_over_expected(path, camera, pick):
    """Median of measured / expected linear green signal over the pixel sets `pick(px, cam, truth, pose)` gives
    (each with whether the expectation has shadows), for the last frame of a still rig; with each set's median
    expected light and size."""
    truth, arrays = load_truth(path)
    prof = profile_of(truth)
    scene = build_scene(truth["scene"]["seed"], prof)
    cam_truth = default_rig(truth["seed"], profile=prof).camera(camera)
    pose = make_trajectory("eval").poses(0.0)
    cam = CameraSim(cam_truth, scene)
    px = surface_pixels(cam, pose)
    msgs, exposures = images(path, camera)
    k = len(msgs) - 1
    delivered = np.flatnonzero(arrays[f"{camera}/delivered"] == 1)
    awb = [arrays[f"{camera}/awb_{c}"][delivered[-1]] for c in "rgb"]
    lin = linearise(decode(msgs[k]), cam_truth, awb)
    vign = vignetting_map(cam_truth.camera.width, cam_truth.camera.height, cam_truth.camera.K,
                          cam_truth.field.vignetting)
    sens = cam_truth.sensor.sensitivity * truth["lux"] * exposures[k].exposure_s * exposures[k].gain
    mix = np.asarray(cam_truth.field.mixing)
    out = []
    for sel, shadows in pick(px, cam, truth, pose):
        e = expected_light(truth, scene, px["p"][sel], px["n"][sel], pose, shadows)
        q = (px["albedo"][sel] * e) @ mix[1] * vign[px["v"][sel], px["u"][sel]] * sens
        m = lin[px["v"][sel], px["u"][sel], 1]
        keep = (q > 0.02) & (q < 0.8) & (m < 0.85)
        out.append((float(np.median(m[keep] / q[keep])), float(np.median(e[keep] @ LUMA)), int(keep.sum())))
    return out


def _pool(sets, i):
    """(weighted mean ratio, weighted mean light, total count) of set i over cameras."""
    w = [s[i][2] for s in sets]
    ratio = float(np.average([s[i][0] for s in sets], weights=w))
    return ratio, float(np.average([s[i][1] for s in sets], weights=w)), int(sum(w))


def measure_falloff(path, cameras=("cam_front", "cam_back")) -> dict:
    """Wall pixels split by the light the configured lamps give them into the dimmest and brightest tenth:
    measured / expected signal in each, and their expected light."""
    def pick(px, cam, truth, pose):
        wall = interior(px, cam) & (np.abs(px["n"][:, 2]) < 0.3) & (px["obj"] == 0) & (px["albedo"][:, 1] > 0.1)
        idx = np.flatnonzero(wall)
        e = expected_light(truth, cam.scene, px["p"][idx], px["n"][idx], pose) @ LUMA
        lo, hi = np.quantile(e, [0.1, 0.9])
        dim, bright = np.zeros(len(wall), bool), np.zeros(len(wall), bool)
        dim[idx[e < lo]], bright[idx[e > hi]] = True, True
        return [(bright, True), (dim, True)]

    sets = [measured_over_expected(path, c, pick) for c in cameras]
    (bright, e_bright, n_bright), (dim, e_dim, n_dim) = _pool(sets, 0), _pool(sets, 1)
    return dict(bright=bright, dim=dim, e_bright=e_bright, e_dim=e_dim, n_bright=n_bright, n_dim=n_dim)


def measure_shadows(path, cameras=("cam_front", "cam_back")) -> dict:
    """Floor pixels the fixtures see partly blocked (shadow: under 80 % of their unshadowed light) and fully
    (lit): measured / expected with shadows and without, pooled over cameras."""
    def pick(px, cam, truth, pose):
        floor = interior(px, cam, 3) & (px["n"][:, 2] > 0.9) & (px["t"] < 7)
        idx = np.flatnonzero(floor)
        lit = expected_light(truth, cam.scene, px["p"][idx], px["n"][idx], pose, True) @ LUMA
        free = expected_light(truth, cam.scene, px["p"][idx], px["n"][idx], pose, False) @ LUMA
        ratio = np.zeros(len(floor))
        ratio[idx] = lit / free
        shadow, sunny = floor & (ratio < 0.8), floor & (ratio > 0.97)
        return [(shadow, True), (sunny, True), (shadow, False), (sunny, False)]

    sets = [measured_over_expected(path, c, pick) for c in cameras]
    (shadow, e_shadow, n_shadow), (sunny, e_sunny, n_sunny) = _pool(sets, 0), _pool(sets, 1)
    shadow_free, sunny_free = _pool(sets, 2)[0], _pool(sets, 3)[0]
    return dict(shadow=shadow, sunny=sunny, shadow_free=shadow_free, sunny_free=sunny_free, n_shadow=n_shadow,
                n_sunny=n_sunny, e_shadow=e_shadow, e_sunny=e_sunny,
                measured_darkening=shadow_free / sunny_free)


def measure_vignetting(seed: int = 0) -> dict:
    """A uniform grey through each webcam (noise, fixed pattern, ISP, JPEG): {camera: (configured corner /
    centre, measured corner / centre extrapolated from patches near the corners, worst patch error)}."""
    scene = build_scene(seed, FIELD)
    out = {}
    for cam_truth in default_rig(seed, profile=FIELD).cameras:
        cam = UvcCamera(CameraSim(cam_truth, scene), 0, seed, 480.0, 0)
        c = cam_truth.camera
        linear = np.full((c.height, c.width, 3), 0.25, np.float32)
        raw, _ = cam.expose(linear, None, 0.0, 0.01, 1.0, np.random.default_rng(0))
        img = cam.develop(raw, np.ones(3), 1.0)
        _, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
        lin = linearise(cv2.imdecode(buf, cv2.IMREAD_COLOR), cam_truth, np.ones(3))[..., 1]
        cx, cy = c.K[0, 2], c.K[1, 2]
        r_max = max(np.hypot(cx - a, cy - b) for a in (0, c.width - 1) for b in (0, c.height - 1))
        centre = lin[int(cy) - 20:int(cy) + 20, int(cx) - 20:int(cx) + 20].mean()
        corner, worst = [], 0.0
        for y0, x0 in ((8, 8), (8, c.width - 24), (c.height - 24, 8), (c.height - 24, c.width - 24)):
            patch = lin[y0:y0 + 16, x0:x0 + 16].mean() / centre
            r2 = ((x0 + 7.5 - cx) ** 2 + (y0 + 7.5 - cy) ** 2) / r_max ** 2
            worst = max(worst, abs(patch - (1 + (cam_truth.field.vignetting - 1) * r2)))
            corner.append((patch - 1) / r2 + 1)
        out[c.name] = (cam_truth.field.vignetting, float(np.mean(corner)), worst)
    return out


def measure_frame_rates(path) -> dict:
    """{camera: (configured fps at the longest exposure, measured fps, median exposure s, median gain,
    longest exposure, largest gain)} from the recorded stamps and exposure topic."""
    truth, _ = load_truth(path)
    rig = default_rig(truth["seed"], profile=profile_of(truth))
    out = {}
    for cam_truth in rig.cameras:
        f = cam_truth.field
        expected = max(r for r in f.frame_rates if 1 / r >= f.max_exposure_s - 1e-9)
        msgs, exposures = images(path, cam_truth.name)
        fps = 1 / np.median(np.diff([m.stamp_ns * 1e-9 for m in msgs]))
        out[cam_truth.name] = (expected, float(fps), float(np.median([e.exposure_s for e in exposures])),
                               float(np.median([e.gain for e in exposures])), f.max_exposure_s, f.max_gain)
    return out


def measure_stamps(path, camera) -> dict:
    """Stamp latency (mean, σ) against the truth's capture times, drops found from the stamps alone against
    the truth's, repeats found from identical payloads, and the configured values."""
    truth, arrays = load_truth(path)
    f = default_rig(truth["seed"], profile=profile_of(truth)).camera(camera).field
    msgs, _ = images(path, camera)
    delivered = arrays[f"{camera}/delivered"]
    capture = arrays[f"{camera}/capture_t"]
    stamps = np.array([m.stamp_ns for m in msgs]) * 1e-9 - truth["epoch_ns"] * 1e-9
    latency = stamps - capture[delivered > 0]
    fps = arrays[f"{camera}/fps"][delivered > 0]
    gaps = np.rint(np.diff(stamps) * fps[1:]).astype(int) - 1
    return dict(latency=float(np.mean(latency)), jitter=float(np.std(latency)), latency_configured=f.latency_s,
                jitter_configured=f.jitter_s, drops_measured=int(np.sum(np.maximum(gaps, 0))),
                drops_true=int(np.sum(delivered == 0)), frames=len(delivered), drop_rate=f.drop_rate,
                repeats_measured=int(sum(a.data == b.data for a, b in zip(msgs, msgs[1:]))),
                repeats_true=int(np.sum(delivered == 2)), dup_rate=f.dup_rate, delivered=len(msgs))


def measure_flicker_bands(path, camera="cam_back") -> dict:
    """Two frames' row profiles against the truth's flicker model: correlation, slope, expected swing."""
    truth, arrays = load_truth(path)
    light = truth["lighting"]
    cam_truth = default_rig(truth["seed"], profile=profile_of(truth)).camera(camera)
    msgs, exposures = images(path, camera)
    delivered = np.flatnonzero(arrays[f"{camera}/delivered"] == 1)
    h = cam_truth.camera.height
    w = 2 * np.pi * 2 * light["mains_hz"]

    def profile(k):
        j = delivered[k]
        awb = [arrays[f"{camera}/awb_{c}"][j] for c in "rgb"]
        rows = np.median(linearise(decode(msgs[k]), cam_truth, awb)[:, 200:1080, 1], axis=1)
        t_rows = arrays[f"{camera}/capture_t"][j] + (np.arange(h) / (h - 1) - 0.5) * cam_truth.field.readout_s
        x = w * exposures[k].exposure_s / 2
        model = 1 + light["flicker_depth"] * np.cos(w * t_rows + light["flicker_phase_rad"]) * np.sin(x) / x
        return rows / (exposures[k].exposure_s * exposures[k].gain), model

    (a, ma), (b, mb) = profile(0), profile(1)
    measured = cv2.GaussianBlur((a / b)[:, None], (1, 0), 4).ravel()[20:-20]
    expected = (ma / mb)[20:-20]
    slope = np.polyfit(expected - expected.mean(), measured - measured.mean(), 1)[0]
    return dict(swing_expected=float(np.ptp(expected)), swing_measured=float(np.ptp(measured)),
                corr=float(np.corrcoef(measured, expected)[0, 1]), slope=float(slope))


def measure_truth_agreement(path, camera) -> dict:
    """LiDAR points (less the truth's per-laser offsets) projected with the true rig: median range minus rendered
    depth at their pixel; share of depth-step points within 2.5 px of a frame edge (true rig, other points,
    the nominal rig)."""
    truth, arrays = load_truth(path)
    prof = profile_of(truth)
    scene = build_scene(truth["scene"]["seed"], prof)
    cam_truth = default_rig(truth["seed"], profile=prof).camera(camera)
    model = get_model(truth["lidar"]["model"])
    with RecordingReader(path) as r:
        packets, stamps = r.velodyne_packets()
    packets, stamps = packets[:3800], stamps[:3800]  # the first five rotations
    pts, _ = decode_packets(packets, model, stamps * 1e-9)
    origin, direction = beam_geometry(model, pts.azimuth, pts.laser)
    offsets = arrays["laser_range_offset_m"] if "laser_range_offset_m" in arrays else np.zeros(model.num_lasers)
    xyz = origin + (pts.distance - offsets[pts.laser])[:, None] * direction
    pose = make_trajectory("eval").poses(0.0)
    depth_map = CameraSim(cam_truth, scene).render(pose).depth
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
    d = depth_map
    quad = np.stack([d[v0, u0], d[v0, u0 + 1], d[v0 + 1, u0], d[v0 + 1, u0 + 1]])
    smooth = np.ptp(quad, axis=0) < 0.03 * quad.min(0)
    depth = ((1 - fv) * ((1 - fu) * quad[0] + fu * quad[1]) + fv * ((1 - fu) * quad[2] + fu * quad[3]))
    diff = (np.linalg.norm(pc[inside], axis=1) - depth)[smooth]
    msgs, _ = images(path, camera)
    grey = cv2.GaussianBlur(cv2.cvtColor(decode(msgs[min(len(msgs) - 1, 14)]), cv2.COLOR_BGR2GRAY), (0, 0), 1.5)
    far_from_edge = cv2.distanceTransform(255 - cv2.Canny(grey, 40, 100), cv2.DIST_L2, 3)
    order = np.lexsort((pts.azimuth, pts.laser))
    step = np.diff(pts.distance[order])
    same_ring = np.diff(pts.laser[order].astype(int)) == 0
    jump = np.zeros(len(order), bool)
    jump[order[:-1][same_ring & (step > 0.5)]] = True  # this point is nearer than the next
    jump[order[1:][same_ring & (step < -0.5)]] = True

    def on_edges(t_cam_lidar, sel):
        _, uv_, inside_ = pixels(t_cam_lidar)
        k = sel & inside_
        return float(np.mean(far_from_edge[uv_[k, 1].astype(int), uv_[k, 0].astype(int)] <= 2.5)), int(k.sum())

    nominal = {cam["name"]: np.array(cam["T_cam_lidar"]) for cam in
               yaml.safe_load(Path(str(path)[:-len(".mcap")] + ".rig.yaml").read_text())["cameras"]}
    hit, n = on_edges(c.T_cam_lidar, jump)
    return dict(median_diff=float(np.median(diff)), compared=int(smooth.sum()), edge_hit=hit, edge_points=n,
                edge_base=on_edges(c.T_cam_lidar, ~jump)[0], edge_hit_nominal=on_edges(nominal[camera], jump)[0])


# ------------------------------------------------------------------------------------------------ LiDAR


def lidar_packets(path):
    with RecordingReader(path) as r:
        return r.velodyne_packets()


def firings(path, max_packets=None):
    """Every firing slot of the recording: laser, channel azimuth, returned distance (0: none)."""
    truth, _ = load_truth(path)
    model = get_model(truth["lidar"]["model"])
    packets, _ = lidar_packets(path)
    packets = packets[:max_packets]
    blocks = packets[:, :1200].reshape(-1, 12, 100)
    block_az = blocks[:, :, 2].astype(np.int64) | (blocks[:, :, 3].astype(np.int64) << 8)
    az = channel_azimuths(model, block_az, dual=False)
    laser = np.broadcast_to(model.laser_of_channel[None, None, :], az.shape)
    slots = blocks[:, :, 4:].reshape(-1, 12, 32, 3)
    raw = slots[..., 0].astype(np.int64) | (slots[..., 1].astype(np.int64) << 8)
    return truth, model, az, laser, raw * model.distance_resolution_m, slots[..., 2]


def cast_firings(truth, model, az, laser):
    """True hit distance, and the surface's own reflectivity and incidence cosine, of each firing (still rig)."""
    scene = build_scene(truth["scene"]["seed"], profile_of(truth))
    pose = make_trajectory(truth["scenario"], truth["duration_s"]).poses(0.0)
    rig = default_rig(truth["seed"], profile=profile_of(truth))
    sim = LidarSim(scene, rig.rig.lidar, rig.lidar, truth["seed"], EPOCH_US)
    origin, direction = beam_geometry(model, az, laser)
    hits, o, d = sim._cast(pose, origin, direction)
    t = np.where(np.isfinite(hits.t), hits.t, 0.0)
    _, surface, cos = sim._shade(t, hits.prim, hits.normal, d, o + t[..., None] * d, physical=True)
    return hits, surface, cos, rig.lidar.field


RANGE_BINS = ((1, 4), (4, 8), (8, 12), (12, 20))
REFLECTIVITY_BINS = ((0, 22), (22, 34), (34, 300))


def measure_dropouts(path, max_packets=3800) -> dict:
    """Share of firings without a return by true range (measured, from the configured detection model, and
    firings) and, between 4 and 12 m, by the surface's reflectivity."""
    truth, model, az, laser, dist, _ = firings(path, max_packets)
    hits, surface, cos, field = cast_firings(truth, model, az, laser)
    hit = np.isfinite(hits.t)
    dropped = (dist == 0) & hit
    t = np.where(hit, hits.t, 0.0)
    expected = field.detect_probability(surface, cos, np.maximum(t, 0.1))
    by_range = []
    for lo, hi in RANGE_BINS:
        sel = hit & (t >= lo) & (t < hi)
        by_range.append((lo, hi, float(dropped[sel].mean()), float(1 - expected[sel].mean()), int(sel.sum())))
    band = hit & (t >= 4) & (t < 12)
    by_refl = []
    for lo, hi in REFLECTIVITY_BINS:
        sel = band & (surface >= lo) & (surface < hi)
        by_refl.append((lo, hi, float(dropped[sel].mean()), float(1 - expected[sel].mean()), int(sel.sum())))
    return dict(by_range=by_range, by_reflectivity=by_refl, hit_share=float(hit.mean()))


def measure_laser_offsets(path, max_packets=3800, walls_only=True) -> dict:
    """Per laser, the median of decoded minus true range on walls (the recovered range offset) against the
    truth's, and each laser's median intensity."""
    truth, arrays = load_truth(path)
    model = get_model(truth["lidar"]["model"])
    packets, stamps = lidar_packets(path)
    pts, _ = decode_packets(packets[:max_packets], model, stamps[:max_packets] * 1e-9)
    hits, surface, cos, field = cast_firings(truth, model, pts.azimuth, pts.laser)
    ok = np.isfinite(hits.t) & (cos > 0.3) & (hits.t > 1.0)
    if walls_only:
        ok &= np.abs(hits.normal[:, 2]) < 0.05
    residual = pts.distance - hits.t
    true = arrays["laser_range_offset_m"] if "laser_range_offset_m" in arrays else np.zeros(model.num_lasers)
    rec, n, intensity = [], [], []
    for k in range(model.num_lasers):
        sel = ok & (pts.laser == k) & (np.abs(residual) < 0.3)
        rec.append(float(np.median(residual[sel])))
        n.append(int(sel.sum()))
        intensity.append(float(np.median(pts.intensity[pts.laser == k])))
    return dict(recovered=np.array(rec), true=np.asarray(true), points=np.array(n), intensity=np.array(intensity),
                gains=arrays.get("laser_intensity_gain"))
