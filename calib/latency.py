"""A camera's stamp latency from a recording of the rig moving: when were its frames really taken?

A webcam's frame is stamped when it reaches the host, tens of milliseconds after its exposure. On a moving
rig the LiDAR, posed by the odometry at the frame's true time, lands on the image where the scene is; at
the stamp's time it lands where the scene has moved past. So for each trial lag δ every frame's LiDAR view
is scored against its image (`edges.terms`: mutual information of intensity and brightness, depth and
intensity edges against image edges) with the LiDAR posed at stamp − δ, and the lag that scores best over
the moving frames is the latency (a parabola through the best lag and its neighbours refines it between
the grid's steps). A still rig says nothing about timing: frames while the rig moves too little are left
out, and too few of them is refused with the reason.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from .camera import rotation_angle_deg
from .edges import BLUR_SCALES_PX, MIN_POINTS, Terms, View, image_levels, lidar_points, terms
from .rig import CameraConfig

LAG_STEP_S = 0.01
MAX_LAG_S = 0.15  # UVC webcams stamp 20–70 ms late; the search goes somewhat beyond
SCORE_LEVEL = 2  # of `edges.BLUR_SCALES_PX`, τ = 4 px at 1280 px: 10 ms moves a side camera's view ~3 px at a walk
MIN_SPEED_M_S = 0.1  # a frame counts when the rig moves at least this fast …
MIN_TURN_DEG_S = 5.0  # … or turns at least this fast
MIN_FRAMES = 10
MIN_GAIN = 1.05  # the best lag's mean score over the worst's: less, and the frames did not see the motion
FRAME_STRIDE = 2  # every other frame (on the field walk: 2.1 / 1.6 ms off against 1.9 / 2.5 with every third)


@dataclass
class Rotation:
    """A registered LiDAR rotation: its scan's rings (for the edges), its points in the world, its time span."""

    ring: np.ndarray
    azimuth: np.ndarray
    intensity: np.ndarray
    world: np.ndarray  # (N, 3), deskewed
    t0: float
    t1: float


@dataclass
class LatencyResult:
    camera: str
    latency_s: float | None  # None: not found (`why`)
    lags_s: np.ndarray
    scores: np.ndarray  # mean score over the frames used, per lag (each frame's score over its own at lag 0)
    frames: int
    why: str = ""


def motion(poses: Callable[[np.ndarray], np.ndarray], t: float, dt: float = 0.05) -> tuple[float, float]:
    """(speed m/s, turn rate °/s) of the rig at time t."""
    a, b = poses(np.array([t - dt, t + dt]))
    rel = np.linalg.inv(a) @ b
    return float(np.linalg.norm(rel[:3, 3]) / (2 * dt)), rotation_angle_deg(rel) / (2 * dt)


def lag_scores(camera: CameraConfig, frames: Iterable[tuple[float, bytes]], rotations: Sequence[Rotation],
               poses: Callable[[np.ndarray], np.ndarray], span: tuple[float, float], lags: np.ndarray
               ) -> tuple[np.ndarray, int]:
    """Each lag's score summed over every `FRAME_STRIDE`-th frame taken while the rig moved (every frame's
    scores over its own at lag 0), and how many frames counted. `frames`: (stamp on the host clock, JPEG),
    decoded only when they count; `span`: the times the poses hold (outside it they would be
    extrapolated)."""
    centres = np.array([0.5 * (r.t0 + r.t1) for r in rotations])
    total, used = np.zeros(len(lags)), 0
    for k, (stamp, jpeg) in enumerate(frames):
        times = stamp - lags
        if k % FRAME_STRIDE or times.min() < span[0] or times.max() > span[1]:
            continue  # (a lag before the first pose or after the last)
        speed, turn = motion(poses, float(times.mean()))
        if speed < MIN_SPEED_M_S and turn < MIN_TURN_DEG_S:
            continue
        image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            continue
        levels = image_levels(image, (BLUR_SCALES_PX[SCORE_LEVEL],))

        def score(t: float, pose: np.ndarray, levels=levels) -> Terms:
            r = rotations[int(np.argmin(np.abs(centres - t)))]
            inv = np.linalg.inv(pose)
            points = lidar_points(r.world @ inv[:3, :3].T + inv[:3, 3], r.ring, r.azimuth, r.intensity)
            return terms([View(points, levels)], camera.T_cam_lidar, camera, 0)

        world_T_lidar = poses(times)
        at_stamp = score(times[0], world_T_lidar[0])
        if at_stamp.points < MIN_POINTS:
            continue  # too little of the scan in view to score
        found = [at_stamp] + [score(t, pose) for t, pose in zip(times[1:], world_T_lidar[1:])]
        total += np.array([t.total(at_stamp) for t in found]) / at_stamp.neutral()
        used += 1
    return total, used


def estimate(camera: CameraConfig, frames: Iterable[tuple[float, bytes]], rotations: Sequence[Rotation],
             poses: Callable[[np.ndarray], np.ndarray], span: tuple[float, float], max_lag_s: float = MAX_LAG_S
             ) -> LatencyResult:
    """The camera's latency: the best-scoring lag, refined between grid steps (a best lag of 0 is reported as
    0: at most half a step), or None with the reason."""
    lags = np.arange(0.0, max_lag_s + 1e-9, LAG_STEP_S)
    total, used = lag_scores(camera, frames, rotations, poses, span, lags)
    scores = total / max(used, 1)
    result = LatencyResult(camera.name, None, lags, scores, used)
    if used < MIN_FRAMES:
        result.why = (f"{used} frames while the rig moved (at least {MIN_FRAMES} needed): walk or turn the rig "
                      f"for a few seconds in view of structure")
        return result
    k = int(np.argmax(scores))
    if scores[k] < MIN_GAIN * scores.min():
        result.why = (f"no lag scores clearly best (best {scores[k]:.3f} against {scores.min():.3f}): the frames "
                      "do not show the motion (too dark, too far, too little structure)")
        return result
    if k == len(lags) - 1:
        result.why = f"the best lag is the longest searched ({lags[k] * 1e3:.0f} ms): search further (--max-lag)"
        return result
    shift = 0.0
    if 0 < k:
        a, b, c = scores[k - 1], scores[k], scores[k + 1]
        den = a - 2 * b + c
        shift = float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den < 0 else 0.0
    result.latency_s = round(float(lags[k] + shift * LAG_STEP_S), 4)  # to 0.1 ms: the frames' jitter is ms
    return result
