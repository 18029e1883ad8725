"""A near object in front of a wall, seen by a camera mounted well off the LiDAR's axis: wall points the
camera cannot see (the simulator's ray casting says which) must not take the object's colour."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calib.camera import rotation
from calib.rig import CameraConfig, LidarConfig
from calib.types import CameraFrame
from fusion.colour import FrameColour
from fusion.colourise import ColouriseOptions, colourise
from recorder.sim import CameraSim, CameraTruth, LidarSim, LidarTruth, build_scene
from recorder.sim.rig import default_rig
from recorder.sim.trajectory import Trajectory, pose_matrices
from recorder.velodyne import assemble_scans, get_model

# the rig stands in the east corridor beside the locker (object 2 of scene 0), facing it across the corridor
LIDAR_POSE = (4.76, 0.45, 1.05, 0.0, 0.0, -np.pi / 2)


def _camera() -> CameraConfig:
    """cam_front's lens, mounted 20 cm to the side of the LiDAR and 8 cm up: a wide baseline, so the object
    hides a broad strip of wall from the camera that the LiDAR sees."""
    base = default_rig(0).rig.camera("cam_front")
    t_lidar_cam = np.eye(4)
    t_lidar_cam[:3, :3] = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # looks along LiDAR x
    t_lidar_cam[:3, :3] = rotation([0, 0, 0.0]) @ t_lidar_cam[:3, :3]
    t_lidar_cam[:3, 3] = [0.05, 0.20, 0.08]
    from dataclasses import replace

    return replace(base, name="cam_side", T_cam_lidar=np.linalg.inv(t_lidar_cam))


@pytest.fixture(scope="module")
def scene_and_scan():
    scene = build_scene(0)
    x, y, z, roll, pitch, yaw = LIDAR_POSE
    traj = Trajectory("still", 0.3, lambda t: tuple(np.full(len(t), v) for v in LIDAR_POSE))
    lidar = LidarSim(scene, LidarConfig(), LidarTruth(), seed=0, epoch_us=1_700_000_000_000_000)
    packets = lidar.simulate(traj, 0.0, 0.25, 0)
    model = get_model("Puck Hi-Res")
    scans = list(assemble_scans(packets.packets, packets.stamps_ns * 1e-9, model))
    scan = max(scans, key=len)
    camera = _camera()
    sim = CameraSim(CameraTruth(camera), scene)
    world_T_lidar = pose_matrices(x, y, z, roll, pitch, yaw)
    render = sim.render(world_T_lidar, ids=False)
    exposure = sim.auto_exposure(render.linear, 480.0)
    image = sim.expose(*sim.sensor_model(render.linear, exposure), np.random.default_rng(0))
    image = cv2.imdecode(np.frombuffer(sim.encode(image), np.uint8), cv2.IMREAD_COLOR)
    return scene, world_T_lidar, scan, camera, CameraFrame(camera.name, scan.stamp, image)


def test_hidden_wall_points_keep_their_own_colour(scene_and_scan):
    scene, world_T_lidar, scan, camera, frame = scene_and_scan
    world = scan.xyz.astype(np.float64) @ world_T_lidar[:3, :3].T + world_T_lidar[:3, 3]
    _, prim = scene.closest(world)
    on_wall = scene.object_id(prim) == 0
    centre = (world_T_lidar @ camera.T_lidar_cam)[:3, 3]
    d = world - centre
    dist = np.linalg.norm(d, axis=1)
    hits = scene.cast(centre.astype(np.float32), (d / dist[:, None]).astype(np.float32))
    hidden_by_object = (hits.t < dist - 0.1 - 0.02 * dist) & (scene.object_id(hits.prim) > 0)
    victims = on_wall & hidden_by_object  # wall points behind the locker as the camera sees it
    # what hides them: a part of the locker the LiDAR sampled (its front, inside the ±10° of the beams), or
    # a part no point stands for (its top, its side face as seen from 20 cm away), which no test on the
    # LiDAR's own points can know about
    hit = centre + hits.t[:, None] * d / dist[:, None]
    rel = (hit - world_T_lidar[:3, 3]) @ world_T_lidar[:3, :3]
    normal = hits.normal * np.sign(np.einsum("ij,ij->i", hits.normal, centre - hit))[:, None]
    toward_lidar = np.einsum("ij,ij->i", normal, world_T_lidar[:3, 3] - hit) > 0.02 * np.linalg.norm(rel, axis=1)
    elevation = np.degrees(np.arctan2(rel[:, 2], np.hypot(rel[:, 0], rel[:, 1])))
    sampled = toward_lidar & (np.abs(elevation) <= 10.0)

    options = ColouriseOptions.for_model(get_model("Puck Hi-Res"))
    plain = {camera.name: FrameColour()}
    with_test, _ = colourise(scan, (camera,), {camera.name: frame}, colour=plain, options=options)
    from dataclasses import replace

    without, _ = colourise(scan, (camera,), {camera.name: frame}, colour=plain,
                           options=replace(options, occlusion=False))
    visible = without.coloured & ~hidden_by_object
    behind_sampled = victims & sampled
    print(f"{victims.sum()} wall points hidden from the camera by the locker ({behind_sampled.sum()} behind parts "
          f"the LiDAR sampled); painted without the occlusion test {(without.coloured & victims).sum()}, with it "
          f"{(with_test.coloured & behind_sampled).sum()} + {(with_test.coloured & victims & ~sampled).sum()} "
          f"behind unsampled parts; visible points lost {(visible & ~with_test.coloured).sum()} of {visible.sum()}")
    assert behind_sampled.sum() >= 300
    assert (without.coloured & victims).sum() == victims.sum()  # Algorithm 1 paints every one of them
    assert (with_test.coloured & behind_sampled).sum() <= 0.2 * behind_sampled.sum()
    assert with_test.occluded[behind_sampled].mean() >= 0.8
    assert (with_test.coloured & visible).sum() >= 0.998 * visible.sum()  # the points it does see are kept
    # the painted victims really carry the locker's colour: far from the wall's truth, unlike the rest
    truth = scene.true_colour(world)
    err_victims = np.abs(without.rgb[victims] / 255.0 - truth[victims]).mean()
    err_visible = np.abs(with_test.rgb[visible] / 255.0 - truth[visible]).mean()
    assert err_victims > 1.5 * err_visible
