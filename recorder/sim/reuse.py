"""When an earlier render or frame of a moving camera may stand in for a later one.

A render serves the frames after it while the rig has moved and turned little since (at walking speed,
0.9 m/s, the two frames after it at 30 fps: 6 cm; `test_moved_render_stands_in_for_the_next_frames`); a
frame's motion blur serves them (the frame moved on, `CameraSim.move_exposure`) while the rig moves over
their exposure and readout as it did over that frame's (about 1.5 px of blur length on these cameras).
"""

from __future__ import annotations

import numpy as np

from .trajectory import Trajectory

REUSE_RENDER_S = 0.1
REUSE_MAX_M = 0.065
REUSE_MAX_DEG = 0.6
REUSE_BLUR_M = 0.002
REUSE_BLUR_DEG = 0.1


def _turn_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2, -1, 1))))


def render_serves(traj: Trajectory, render_t: float, t: float) -> bool:
    """Whether the render at `render_t` may stand in for the frame at t: the camera moved and turned little."""
    if t - render_t > REUSE_RENDER_S:
        return False
    a, b = traj.poses(render_t), traj.poses(t)
    return bool(np.linalg.norm(b[:3, 3] - a[:3, 3]) <= REUSE_MAX_M and _turn_deg(a, b) <= REUSE_MAX_DEG)


def same_motion(traj: Trajectory, t0: float, exposure0_s: float, t1: float, exposure1_s: float,
                readout_s: float = 0.0) -> bool:
    """Whether the rig moves over the frame at t1's exposure (and readout) as it did over the frame at t0's."""
    def motion(tc: float, e: float) -> np.ndarray:
        return np.linalg.inv(traj.poses(tc - e / 2)) @ traj.poses(tc + e / 2)

    spans = [(exposure0_s, exposure1_s)] + ([(readout_s, readout_s)] if readout_s > 0 else [])
    for e0, e1 in spans:  # the motion blur, the rolling shutter
        m0, m1 = motion(t0, e0), motion(t1, e1)
        if np.linalg.norm(m1[:3, 3] - m0[:3, 3]) > REUSE_BLUR_M or _turn_deg(m0, m1) > REUSE_BLUR_DEG:
            return False
    return True
