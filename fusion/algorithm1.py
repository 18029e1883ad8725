"""The paper's Algorithm 1 as published, in plain numpy + OpenCV: the anchor fusion is measured against.

Per camera: undistort the whole image, transform the points into the camera frame, drop z < 0, project
with K, keep points inside the image, colour each by the mean of its 3×3 pixel neighbourhood; the next
camera overwrites points it also sees (the paper removes duplicates; which copy survives is unstated).
No occlusion test, no lens-validity cull, no choice between overlapping views.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from calib.rig import CameraConfig
from calib.types import CameraFrame, Scan


def undistort_frame(camera: CameraConfig, image: np.ndarray) -> np.ndarray:
    """The frame resampled to an ideal pinhole with the same K (what Algorithm 1 projects into)."""
    if camera.model == "fisheye":
        return cv2.fisheye.undistortImage(image, camera.K, camera.D, Knew=camera.K)
    return cv2.undistort(image, camera.K, camera.D)


def algorithm1(scan: Scan, cameras: Sequence[CameraConfig], frames: Mapping[str, CameraFrame],
               undistorted: Mapping[str, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb (N, 3) uint8, coloured (N,) bool, camera index (N,) int8) by Algorithm 1. `undistorted` may hold
    images already undistorted (to time the projection apart from the undistortion)."""
    n = len(scan)
    rgb = np.zeros((n, 3), np.uint8)
    coloured = np.zeros(n, bool)
    camera_of = np.full(n, -1, np.int8)
    p = np.asarray(scan.xyz, np.float64)
    for ci, cam in enumerate(cameras):
        frame = frames.get(cam.name)
        if frame is None or not cam.calibrated:
            continue
        image = (undistorted[cam.name] if undistorted is not None
                 else undistort_frame(cam, frame.image_at(cam.width, cam.height)))
        if image.ndim == 2:
            image = image[:, :, None].repeat(3, axis=2)
        mean = cv2.blur(image, (3, 3), borderType=cv2.BORDER_REFLECT_101)
        t = cam.T_cam_lidar
        pc = p @ t[:3, :3].T + t[:3, 3]
        front = pc[:, 2] > 0
        z = np.where(front, pc[:, 2], 1.0)
        u = cam.K[0, 0] * pc[:, 0] / z + cam.K[0, 2]
        v = cam.K[1, 1] * pc[:, 1] / z + cam.K[1, 2]
        iu, iv = np.rint(u).astype(np.int64), np.rint(v).astype(np.int64)
        inside = front & (iu >= 0) & (iu < cam.width) & (iv >= 0) & (iv < cam.height)
        idx = np.flatnonzero(inside)
        rgb[idx] = mean[iv[idx], iu[idx], ::-1]
        coloured[idx] = True
        camera_of[idx] = ci
    return rgb, coloured, camera_of
