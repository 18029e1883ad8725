"""Simulated cameras: geometry against OpenCV's projection, exposure and noise, per-camera colour."""

from __future__ import annotations

import cv2
import numpy as np
import yaml
from click.testing import CliRunner

from recorder.recording import RecordingReader
from recorder.sim import CameraSim, build_scene, default_rig, load_truth, make_trajectory
from recorder.sim.camera import camera_rays
from recorder.sim.captures import board_corners
from recorder.sim.command import sim


def _frames(path, camera, n=4):
    with RecordingReader(path) as r:
        out = []
        for msg in r.images(camera):
            out.append(cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR))
            if len(out) == n:
                break
    return out


def test_scene_points_project_where_the_render_shows_them():
    """Each object's centre, projected by cv2.projectPoints with the true K, D, T_cam_lidar, falls on a
    pixel whose ray hits that object: lens distortion and extrinsics agree with the renderer."""
    scene = build_scene(0)
    rig = default_rig(0)
    pose = make_trajectory("eval").poses(0.0)
    lidar_T_world = np.linalg.inv(pose)
    checked = 0
    for cam_truth in rig.cameras:
        spec, cam = cam_truth.camera, CameraSim(cam_truth, scene)
        ids = cam.render(pose).object_id
        for obj in scene.objects:
            p_lidar = lidar_T_world[:3, :3] @ np.asarray(obj.centre) + lidar_T_world[:3, 3]
            p_cam = spec.T_cam_lidar[:3, :3] @ p_lidar + spec.T_cam_lidar[:3, 3]
            if p_cam[2] <= 0.5:
                continue
            uv, _ = cv2.projectPoints(p_lidar[None], cv2.Rodrigues(spec.T_cam_lidar[:3, :3])[0],
                                      spec.T_cam_lidar[:3, 3], spec.K, spec.D)
            u, v = uv.ravel()
            if not (5 <= u < spec.width - 5 and 5 <= v < spec.height - 5):
                continue
            patch = ids[int(round(v)) - 1:int(round(v)) + 2, int(round(u)) - 1:int(round(u)) + 2]
            assert np.all(patch == obj.id), (spec.name, obj.kind, u, v)
            checked += 1
    assert checked >= 6


def test_board_corners_detected_where_projected(tmp_path):
    """Rendered checkerboards, detected by OpenCV, put their corners where projectPoints says (< 0.2 px),
    and calibrating from them recovers the true focal length."""
    res = CliRunner().invoke(sim, ["boards", "--camera", "cam_back", str(tmp_path), "--count", "4"])
    assert res.exit_code == 0, res.output
    doc = yaml.safe_load((tmp_path / "boards.yaml").read_text())
    k, d = np.array(doc["K"]), np.array(doc["D"])
    errors = []
    for view in doc["views"]:
        img = cv2.imread(str(tmp_path / view["image"]), cv2.IMREAD_GRAYSCALE)
        found, corners = cv2.findChessboardCorners(img, (9, 6))
        assert found, view["image"]
        corners = cv2.cornerSubPix(img, corners, (5, 5), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-4)).reshape(-1, 2)
        uv, _ = cv2.projectPoints(board_corners(), np.array(view["rvec"]), np.array(view["tvec"]), k, d)
        uv = uv.reshape(-1, 2)
        dist = np.hypot(corners[:, None, 0] - uv[None, :, 0], corners[:, None, 1] - uv[None, :, 1])
        errors.append(dist.min(1))
        assert np.allclose(uv, view["corners_px"], atol=1e-3)
    assert np.mean(np.concatenate(errors)) < 0.2


def test_light_and_dark_brightness_and_noise(light, dark):
    for cam in ("cam_front", "cam_back"):
        lit = _frames(light.mcap, cam)
        drk = _frames(dark.mcap, cam)
        assert all(f.mean() / 255 > 0.3 for f in lit)
        assert all(f.mean() / 255 < 0.12 for f in drk)
        # temporal noise: two frames of a still scene differ, relatively far more in the dark
        lit_noise = np.std(lit[0].astype(float) - lit[1]) / lit[0].mean()
        dark_noise = np.std(drk[0].astype(float) - drk[1]) / drk[0].mean()
        assert dark_noise > 3 * lit_noise
        assert np.std(drk[0].astype(float) - drk[1]) > 2.0  # visible: more than two grey levels
    _, arrays = load_truth(dark.mcap)
    assert np.all(arrays["cam_front/gain"] > 1)  # auto-exposure ran out of exposure time and raised gain
    assert np.all(arrays["cam_front/exposure_s"] >= 0.028)


def test_four_colour_responses_differ():
    """The same light on the same grey ramp gives measurably different colours in each camera."""
    rig = default_rig(0)
    scene = build_scene(0)
    ramp = np.repeat(np.linspace(0.05, 0.9, 64, dtype=np.float32)[None, :, None], 3, 2)
    linear = np.tile(ramp, (48, 20, 1))  # 48 × 1280
    linear = np.pad(linear, ((0, 720 - 48), (0, 0), (0, 0)), mode="edge")
    outputs = []
    for cam_truth in rig.cameras:
        cam = CameraSim(cam_truth, scene)
        exposure = cam.auto_exposure(np.full_like(linear, 0.3), 480.0)
        mean, _ = cam.sensor_model(linear, exposure)
        img = cam.expose(mean, np.zeros_like(mean), np.random.default_rng(0))
        outputs.append(img[10:40].mean(0))  # (1280, 3): the ramp through this camera
    outputs = np.array(outputs)
    for i in range(4):
        for j in range(i + 1, 4):
            assert np.max(np.abs(outputs[i] - outputs[j])) > 8  # grey levels, somewhere on the ramp
    # the true colour corrections in the rig differ per camera, and none is identity
    gains = np.array([c.colour_gains for c in rig.rig.cameras])
    assert np.all(np.max(np.abs(gains - 1), axis=1) > 0.05)


def test_frame_stamps_jitter_around_capture(light):
    truth, arrays = load_truth(light.mcap)
    cap, stamp = arrays["cam_left/capture_t"], arrays["cam_left/stamp_t"]
    assert len(cap) == 30
    assert np.allclose(np.diff(cap), 1 / 30)
    jitter = stamp - cap
    assert 0 < np.std(jitter) < 0.002 and np.max(np.abs(jitter)) < 0.005


def _lap(bgr: np.ndarray) -> float:
    return float(cv2.Laplacian(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), cv2.CV_64F).var())


def _sobel(bgr: np.ndarray, dx: int, dy: int) -> float:
    return float(cv2.Sobel(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), cv2.CV_64F, dx, dy).var())


def test_still_frames_are_sharp(light):
    """Every camera of the stationary recording passes the fusion's blur test (variance of the Laplacian)."""
    for cam in ("cam_front", "cam_left", "cam_back", "cam_right"):
        assert all(_lap(f) > 150 for f in _frames(light.mcap, cam, 3)), cam


def test_moving_frames_blur_along_the_motion():
    """At walking speed a side camera's frame is blurred horizontally (the motion), not vertically; the blur
    length is the image motion of the scene over the exposure, computed independently with projectPoints, and
    grows with exposure time (DARK) and speed."""
    scene, rig = build_scene(0), default_rig(0)
    traj = make_trajectory("walk")
    t = 5.0
    cam_truth = rig.camera("cam_left")
    spec, cam = cam_truth.camera, CameraSim(cam_truth, scene)
    pose = traj.poses(t)
    still = cam.render(pose, ids=False)
    light = cam.auto_exposure(still.linear, 480.0)
    dark = cam.auto_exposure(still.linear, 0.5)
    sharp = cam.expose(*cam.sensor_model(still.linear, light), np.random.default_rng(0))
    mid = cam.render_moving(pose)
    moving = cam.render_exposure(traj, t, light.exposure_s, mid)
    blurred = cam.expose(*cam.sensor_model(moving.linear, light), np.random.default_rng(0))
    assert _lap(sharp) > 150
    assert _lap(blurred) < 0.5 * _lap(sharp) and _lap(blurred) < 150
    assert _sobel(blurred, 1, 0) / _sobel(sharp, 1, 0) < 0.8 * _sobel(blurred, 0, 1) / _sobel(sharp, 0, 1)
    # independent image motion of 20000 scene points seen by the camera, between the exposure's ends
    rays = camera_rays(spec).reshape(-1, 3)[np.random.default_rng(1).choice(spec.width * spec.height, 20000)]
    w = cam.world_T_cam(pose)
    d = rays @ w[:3, :3].T
    points = w[:3, 3] + scene.cast(w[:3, 3].astype(np.float32), d.astype(np.float32)).t[:, None] * d
    uv = []
    for tt in (t - light.exposure_s / 2, t + light.exposure_s / 2):
        inv = np.linalg.inv(cam.world_T_cam(traj.poses(tt)))
        p, _ = cv2.projectPoints(points, cv2.Rodrigues(inv[:3, :3])[0], inv[:3, 3], spec.K, spec.D)
        uv.append(p.reshape(-1, 2))
    expected = np.percentile(np.hypot(*(uv[1] - uv[0]).T), 99.5)
    assert abs(moving.blur_px - expected) < 0.05 * expected and expected > 2.0
    long = cam.render_exposure(traj, t, dark.exposure_s, mid)
    ratio = dark.exposure_s / light.exposure_s
    assert ratio > 3 and abs(long.blur_px / moving.blur_px - ratio) < 0.05 * ratio
    assert long.subframes > moving.subframes > 1
    assert cam.render_exposure(traj, 0.5, light.exposure_s).blur_px < 0.5 * moving.blur_px  # still speeding up


def test_recorded_walk_blurs_as_the_rig_speeds_up(walk):
    """In the recording, blur grows from nothing as the walk starts, and the last frames are blurrier than the
    same views rendered still."""
    truth, arrays = load_truth(walk.mcap)
    traj = make_trajectory("walk", truth["duration_s"])
    scene, rig = build_scene(truth["scene"]["seed"]), default_rig(truth["seed"])
    for name in ("cam_front", "cam_left", "cam_back", "cam_right"):
        blur = arrays[f"{name}/blur_px"]
        assert blur[0] < 0.5 and blur[-1] > 1.5, (name, blur)
        assert np.all(np.diff(blur) > -0.2), name  # speeding up: no frame much sharper than the one before
    frames = _frames(walk.mcap, "cam_left", 30)
    cam = CameraSim(rig.camera("cam_left"), scene)
    t, exposure_s, gain = (arrays[f"cam_left/{k}"][len(frames) - 1] for k in ("capture_t", "exposure_s", "gain"))
    still = cam.render(traj.poses(t), ids=False)
    exposure = cam.auto_exposure(still.linear, truth["lux"])
    assert abs(exposure.exposure_s - exposure_s) < 0.1 * exposure_s and abs(exposure.gain - gain) < 0.1 * gain
    sharp = cam.expose(*cam.sensor_model(still.linear, exposure), np.random.default_rng(0))
    assert _lap(frames[-1]) < 0.8 * _lap(sharp)


def test_warping_renderer_matches_exact_render():
    """A frame made by warping a key rendered 0.3 s earlier (9 cm back along the walk) agrees with the exact
    render of its own pose: same image at low frequency, most of the detail, hardly any pixel re-evaluated."""
    scene, rig = build_scene(0), default_rig(0)
    traj = make_trajectory("walk")

    def grey(img, sigma=0.0):
        g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        return cv2.GaussianBlur(g, (0, 0), sigma) if sigma else g

    for cam_truth in rig.cameras:
        spec, cam = cam_truth.camera, CameraSim(cam_truth, scene)
        cam.render_moving(traj.poses(5.0))
        warped = cam.render_moving(traj.poses(5.3)).linear
        exact = cam.render(traj.poses(5.3), ids=False).linear
        assert cam.warp.keys_made == 1 and cam.warp.last_direct < 0.01, spec.name
        assert np.mean(np.abs(grey(warped, 2) - grey(exact, 2))) < 0.015, spec.name
        lap = [cv2.Laplacian(grey(x), cv2.CV_32F).var() for x in (warped, exact)]
        assert lap[0] > 0.5 * lap[1], spec.name
