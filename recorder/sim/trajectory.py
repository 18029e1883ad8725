"""Rig trajectories: world_T_lidar (4×4) as a vectorised function of time since the recording start.

- `eval`: the paper's evaluation, stationary at the crossing and gently tilted;
- `calib`: stationary, then small translations and rotations from that pose with holds in between, the
  capture targetless extrinsic calibration needs (several viewpoints, sharp frames at each);
- `walk`: pushed along the west corridor, through the crossing with a left turn, up the north corridor,
  with trolley bumps.
Holds are exactly constant, so the renderer can reuse a frame whose pose has not changed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

SENSOR_HEIGHT_M = 1.05
SCENARIOS = ("eval", "calib", "walk")
DEFAULT_DURATION_S = {"eval": 25.0, "calib": 20.0, "walk": 30.0}

Pose6 = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def pose_matrices(x, y, z, roll, pitch, yaw) -> np.ndarray:
    """(N, 4, 4) from position and roll/pitch/yaw in radians (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    x, y, z, roll, pitch, yaw = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in (x, y, z, roll, pitch, yaw)))
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    m = np.zeros(x.shape + (4, 4))
    m[..., 0, 0] = cy * cp
    m[..., 0, 1] = cy * sp * sr - sy * cr
    m[..., 0, 2] = cy * sp * cr + sy * sr
    m[..., 1, 0] = sy * cp
    m[..., 1, 1] = sy * sp * sr + cy * cr
    m[..., 1, 2] = sy * sp * cr - cy * sr
    m[..., 2, 0] = -sp
    m[..., 2, 1] = cp * sr
    m[..., 2, 2] = cp * cr
    m[..., 0, 3], m[..., 1, 3], m[..., 2, 3], m[..., 3, 3] = x, y, z, 1.0
    return m


@dataclass(frozen=True)
class Trajectory:
    name: str
    duration: float
    _fn: Callable[[np.ndarray], Pose6]

    def poses(self, t: np.ndarray | float) -> np.ndarray:
        """world_T_lidar at each time (s since start): (N, 4, 4), or (4, 4) for a scalar."""
        t_arr = np.asarray(t, np.float64)
        m = pose_matrices(*self._fn(np.atleast_1d(t_arr).ravel()))
        return m[0] if t_arr.ndim == 0 else m.reshape(t_arr.shape + (4, 4))

    def is_static(self, t0: float, t1: float, samples: int = 5) -> bool:
        """True when the pose is exactly the same throughout [t0, t1]."""
        p = self.poses(np.linspace(t0, t1, samples))
        return bool(np.all(p == p[0]))


_EVAL_POSE = (0.12, -0.08, SENSOR_HEIGHT_M, np.deg2rad(-1.8), np.deg2rad(2.6), np.deg2rad(8.0))


def _const(t: np.ndarray, pose: tuple[float, ...]) -> Pose6:
    return tuple(np.full(t.shape, v) for v in pose)  # type: ignore[return-value]


def _ease(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3 - 2 * u)


# Offsets (dx, dy, dz m; droll, dpitch, dyaw deg) from the stationary pose, visited in turn.
_CALIB_MOVES = np.array([
    [0.25, 0.00, 0.00, 0.0, 0.0, 8.0],
    [0.05, 0.20, 0.03, 0.0, 4.0, -6.0],
    [-0.20, -0.15, 0.05, 2.0, 0.0, 12.0],
    [0.10, 0.25, -0.05, -3.0, -3.0, -10.0],
    [-0.15, 0.10, 0.00, 1.5, 2.0, 5.0],
    [0.00, 0.00, 0.00, 0.0, 0.0, 0.0],
])


def _calib(t: np.ndarray, duration: float) -> Pose6:
    still = max(0.5, 0.3 * duration)  # 6 s of a 20 s capture; short test captures move after 0.5 s
    move, hold = 1.5, 1.0
    base = np.array(_EVAL_POSE)
    keys = np.vstack([np.zeros(6), _CALIB_MOVES])
    keys[:, 3:] = np.deg2rad(keys[:, 3:])
    s = np.maximum(t - still, 0.0)
    seg = np.floor(s / (move + hold)).astype(np.int64)
    u = _ease((s - seg * (move + hold)) / move)
    a = keys[seg % (len(keys) - 1)]
    b = keys[seg % (len(keys) - 1) + 1]
    off = a + (b - a) * u[:, None]
    out = base[None, :] + off
    return tuple(out[:, i] for i in range(6))  # type: ignore[return-value]


def _walk(t: np.ndarray, speed: float = 0.9, radius: float = 0.8, start: float = 14.0, ramp: float = 1.5) -> Pose6:
    # distance along the path with a smooth start
    s = np.where(t < ramp, speed * t * t / (2 * ramp), speed * (t - ramp / 2))
    leg1 = start - radius
    arc = np.pi / 2 * radius
    x = np.empty_like(s)
    y = np.empty_like(s)
    heading = np.empty_like(s)
    a = s < leg1
    x[a], y[a], heading[a] = -start + s[a], 0.0, 0.0
    b = (s >= leg1) & (s < leg1 + arc)
    phi = (s[b] - leg1) / radius
    x[b], y[b], heading[b] = -radius + radius * np.sin(phi), radius - radius * np.cos(phi), phi
    c = s >= leg1 + arc
    x[c], y[c], heading[c] = 0.0, radius + (s[c] - leg1 - arc), np.pi / 2
    moving = np.clip(t / ramp, 0, 1)
    roll = np.deg2rad(0.3) * np.sin(2 * np.pi * 1.1 * t + 1.0) * moving
    pitch = np.deg2rad(0.4) * np.sin(2 * np.pi * 1.7 * t) * moving
    z = SENSOR_HEIGHT_M + 0.003 * np.sin(2 * np.pi * 2.3 * t + 0.5) * moving
    yaw = heading + np.deg2rad(0.5) * np.sin(2 * np.pi * 0.4 * t) * moving
    return x, y, z, roll, pitch, yaw


def make_trajectory(scenario: str, duration: float | None = None) -> Trajectory:
    """The named scenario's trajectory; `duration` defaults per scenario (eval 25 s, calib 20 s, walk 30 s)."""
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; choose one of {', '.join(SCENARIOS)}")
    dur = float(DEFAULT_DURATION_S[scenario] if duration is None else duration)
    if dur <= 0:
        raise ValueError(f"duration must be positive, got {dur}")
    if scenario == "eval":
        return Trajectory("eval", dur, lambda t: _const(t, _EVAL_POSE))
    if scenario == "calib":
        return Trajectory("calib", dur, lambda t: _calib(t, dur))
    return Trajectory("walk", dur, _walk)
