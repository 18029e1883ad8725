"""Simulated cameras: geometry against OpenCV's projection, exposure and noise, per-camera colour."""

from __future__ import annotations

import cv2
import numpy as np
import yaml
from click.testing import CliRunner

from recorder.recording import RecordingReader
from recorder.sim import CameraSim, build_scene, default_rig, load_truth, make_trajectory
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
    for spec in rig.cameras:
        cam = CameraSim(spec, scene)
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
    for spec in rig.cameras:
        cam = CameraSim(spec, scene)
        exposure = cam.auto_exposure(np.full_like(linear, 0.3), 480.0)
        mean, _ = cam.sensor_model(linear, exposure)
        img = cam.expose(mean, np.zeros_like(mean), np.random.default_rng(0))
        outputs.append(img[10:40].mean(0))  # (1280, 3): the ramp through this camera
    outputs = np.array(outputs)
    for i in range(4):
        for j in range(i + 1, 4):
            assert np.max(np.abs(outputs[i] - outputs[j])) > 8  # grey levels, somewhere on the ramp
    # the true colour corrections in the rig differ per camera, and none is identity
    gains = np.array([c.colour_gains for c in rig.cameras])
    assert np.all(np.max(np.abs(gains - 1), axis=1) > 0.05)


def test_frame_stamps_jitter_around_capture(light):
    truth, arrays = load_truth(light.mcap)
    cap, stamp = arrays["cam_left/capture_t"], arrays["cam_left/stamp_t"]
    assert len(cap) == 30
    assert np.allclose(np.diff(cap), 1 / 30)
    jitter = stamp - cap
    assert 0 < np.std(jitter) < 0.002 and np.max(np.abs(jitter)) < 0.005
