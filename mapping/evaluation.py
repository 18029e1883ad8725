"""How far an estimated trajectory is from the truth (the simulator's, or a survey's).

Both trajectories are taken relative to their own first pose, so that the estimate (which starts at the
origin) and the truth (which starts wherever the rig stood) share a frame: the LiDAR's at the first
estimated pose. No other alignment is fitted: a drift along a corridor stays visible as the error it is.
Errors are split along the start frame's axes (x forward, y left, z up for the rig), so that the
corridor's degenerate axis shows apart from the well-constrained ones.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TrajectoryError:
    ate_m: float  # root mean square of the position errors
    final_m: float  # the position error at the last pose
    distance_m: float  # the true path length over the compared span
    axis_rms_m: tuple[float, float, float]  # RMS error along the start frame's x, y, z

    @property
    def drift_pct(self) -> float:
        """The final error as a share of the distance travelled (0 for a rig that did not move)."""
        return 100.0 * self.final_m / self.distance_m if self.distance_m > 0.05 else 0.0

    def line(self) -> str:
        x, y, z = (1e3 * v for v in self.axis_rms_m)
        return (f"ATE {self.ate_m * 1e3:.0f} mm over {self.distance_m:.2f} m (final {self.final_m * 1e3:.0f} mm, "
                f"drift {self.drift_pct:.1f} %; RMS along x/y/z {x:.0f}/{y:.0f}/{z:.0f} mm)")


def _truth_at(t: np.ndarray, truth_t: np.ndarray, truth_poses: np.ndarray) -> np.ndarray:
    """Truth positions at `t`, linearly interpolated; rotation of the nearest truth sample."""
    out = truth_poses[np.clip(np.searchsorted(truth_t, t), 0, len(truth_t) - 1)].copy()
    for k in range(3):
        out[:, k, 3] = np.interp(t, truth_t, truth_poses[:, k, 3])
    return out


def trajectory_error(times: Sequence[float], poses: Sequence[np.ndarray], truth_t: np.ndarray,
                     truth_poses: np.ndarray) -> TrajectoryError:
    """Error of `poses` (world_T_lidar at `times`) against the truth sampled at `truth_t` (same clock)."""
    t = np.asarray(times, np.float64)
    est = np.asarray(poses, np.float64).reshape(-1, 4, 4)
    if len(t) == 0:
        raise ValueError("no poses to compare")
    inside = (t >= truth_t[0]) & (t <= truth_t[-1])
    t, est = t[inside], est[inside]
    if len(t) == 0:
        raise ValueError("the poses lie outside the truth's time span (different clocks?)")
    truth = _truth_at(t, np.asarray(truth_t, np.float64), np.asarray(truth_poses, np.float64))
    rel_truth = np.linalg.inv(truth[0]) @ truth
    rel_est = np.linalg.inv(est[0]) @ est
    err = rel_est[:, :3, 3] - rel_truth[:, :3, 3]
    dist = float(np.linalg.norm(np.diff(rel_truth[:, :3, 3], axis=0), axis=1).sum())
    return TrajectoryError(float(np.sqrt((err ** 2).sum(1).mean())), float(np.linalg.norm(err[-1])), dist,
                           tuple(float(v) for v in np.sqrt((err ** 2).mean(0))))

