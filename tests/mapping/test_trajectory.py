"""The trajectory as a pose function of time: interpolation on SE(3), and the fast second-order path of
`transform` against the exact per-point poses."""

from __future__ import annotations

import numpy as np

from mapping.evaluation import trajectory_error
from mapping.lie import exp_rotation, se3_exp, se3_exp_many, se3_log
from mapping.odometry import Trajectory


def _pose(angle_z: float, t: tuple[float, float, float]) -> np.ndarray:
    p = np.eye(4)
    p[:3, :3] = exp_rotation(np.array([0.0, 0.0, angle_z]))
    p[:3, 3] = t
    return p


def test_interpolation_is_exact_for_a_steady_turn():
    traj = Trajectory()
    for k in range(4):
        traj.append(0.1 * k, _pose(0.05 * k, (0.1 * k, 0.0, 0.0)))
    mid = traj(np.array([0.15]))[0]
    np.testing.assert_allclose(mid, _pose(0.075, (0.15, 0.0, 0.0)), atol=1e-12)
    ahead = traj(np.array([0.35]))[0]  # past the last pose: the last motion goes on
    np.testing.assert_allclose(ahead, _pose(0.175, (0.35, 0.0, 0.0)), atol=1e-12)


def test_transform_fast_path_matches_per_point_poses():
    rng = np.random.default_rng(0)
    traj = Trajectory()
    traj.append(0.0, _pose(0.0, (0.0, 0.0, 0.0)))
    traj.append(0.1, _pose(np.radians(3.0), (0.12, 0.01, 0.0)))  # 30°/s, a brisk turn
    xyz = rng.uniform(-20, 20, (5000, 3))
    t = rng.uniform(0.0, 0.1, 5000)
    fast = traj.transform(xyz, t)
    poses = traj(t)
    exact = np.einsum("nij,nj->ni", poses[:, :3, :3], xyz) + poses[:, :3, 3]
    assert np.abs(fast - exact).max() < 7e-4  # (rotation in 100 ms)³ / 6 × range: 0.67 mm at 28 m


def test_transform_kernel_matches_its_reference():
    """The numba pass of `transform` against its numpy form, on a scan's float32 points and on float64."""
    rng = np.random.default_rng(4)
    traj = Trajectory()
    traj.append(0.0, _pose(0.3, (1.0, -2.0, 0.5)))
    traj.append(0.1, _pose(0.3 + np.radians(3.0), (1.12, -1.99, 0.51)))
    t = rng.uniform(0.0, 0.1, 3000)
    for xyz in (rng.uniform(-30, 30, (3000, 3)).astype(np.float32), rng.uniform(-30, 30, (3000, 3))):
        ours, ref = traj.transform(xyz, t), traj.transform(xyz, t, backend="numpy")
        assert np.abs(ours - ref).max() < 1e-9
        assert np.abs(ref - traj.transform(xyz, None)).max() > 0.1  # the times matter: the test can fail


def test_se3_exp_many_is_se3_exp_of_each():
    """The batch against the one-at-a-time exponential, through its small-angle series and beyond."""
    rng = np.random.default_rng(5)
    xs = np.vstack([np.zeros((1, 6))] + [rng.normal(0, s, (20, 6)) for s in (1e-9, 1e-6, 1e-3, 0.3, 2.0)])
    for x, m in zip(xs, se3_exp_many(xs)):
        np.testing.assert_allclose(m, se3_exp(x), rtol=0, atol=1e-14)


def test_trajectory_error_of_a_drift_along_x():
    truth_t = np.linspace(0, 10, 101)
    truth = np.stack([_pose(0.0, (1.0 + 0.8 * t, 2.0, 0.0)) for t in truth_t])  # starts away from the origin
    est_t = truth_t[::10]
    est = [_pose(0.0, (0.76 * t, 0.0, 0.0)) for t in est_t]  # 5 % short along x
    err = trajectory_error(est_t, est, truth_t, truth)
    assert abs(err.distance_m - 8.0) < 1e-9
    assert abs(err.final_m - 0.4) < 1e-9 and abs(err.drift_pct - 5.0) < 1e-6
    assert err.axis_rms_m[1] < 1e-12 and err.axis_rms_m[2] < 1e-12


def test_se3_log_inverts_exp():
    rng = np.random.default_rng(1)
    for _ in range(20):
        xi = np.concatenate([rng.normal(0, 0.5, 3), rng.normal(0, 0.4, 3)])
        np.testing.assert_allclose(se3_log(se3_exp(xi)), xi, atol=1e-9)
    steady = se3_exp(np.array([1.0, 0.0, 0.0, 0.0, 0.0, np.pi / 2]))  # quarter circle at unit speed
    np.testing.assert_allclose(steady[:3, 3], [2 / np.pi, 2 / np.pi, 0.0], atol=1e-12)


def test_interpolation_over_a_long_trajectory_matches_the_whole_one():
    rng = np.random.default_rng(2)
    traj = Trajectory()
    for k in range(200):
        traj.append(0.1 * k, _pose(0.01 * k + 0.002 * rng.normal(), (0.09 * k, 0.01 * rng.normal(), 0.0)))
    t = np.array([-0.05, 0.0, 3.33, 7.0, 12.01, 19.9, 20.3])
    times, poses = np.asarray(traj.times), np.stack(traj.poses)
    for k, tk in enumerate(t):  # each time alone against the pair of poses around it
        i = int(np.clip(np.searchsorted(times, tk) - 1, 0, len(times) - 2))
        pair = Trajectory([times[i], times[i + 1]], [poses[i], poses[i + 1]])
        np.testing.assert_allclose(traj(t)[k], pair(np.array([tk]))[0], atol=1e-12)
