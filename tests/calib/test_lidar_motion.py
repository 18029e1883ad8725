"""The capture's LiDAR motion: the point-to-plane steps between rotations, on threads and against the truth."""

from __future__ import annotations

import numpy as np

from calib.lidar_motion import odometry, scan_steps
from mapping.evaluation import _truth_at
from recorder.sim.record import true_trajectory
from replay.calib_recording import read_scans


def test_the_steps_on_threads_are_the_one_thread_steps_and_hold_still(calib_moving):
    """A 1.5 s capture, still for 0.5 s and then its first move: the steps measured side by side on two
    threads are the one thread's bit for bit; while the rig stands still they stay within millimetres
    (KISS-ICP's own poses jitter by centimetres there, which is why the steps are measured again)."""
    _streams, scans = read_scans(calib_moving.mcap, None)
    guess = odometry(scans)
    one = scan_steps(scans, guess, workers=1)
    np.testing.assert_array_equal(one, scan_steps(scans, guess, workers=2))
    truth = _truth_at(np.array([s.stamp for s in scans]), *true_trajectory(calib_moving.mcap))
    truth = np.linalg.inv(truth[0]) @ truth
    still = np.linalg.norm(truth[:, :3, 3], axis=1) < 0.001
    steps_still = np.linalg.norm(one[still, :3, 3], axis=1).max()
    kiss_still = np.linalg.norm((np.linalg.inv(guess[0]) @ guess[still])[:, :3, 3], axis=1).max()
    moved, true_moved = np.linalg.norm(one[-1, :3, 3]), np.linalg.norm(truth[-1, :3, 3])
    print(f"{still.sum()} still rotations: steps within {1000 * steps_still:.1f} mm, KISS-ICP within "
          f"{1000 * kiss_still:.1f} mm; then moved {1000 * moved:.0f} mm (truth {1000 * true_moved:.0f} mm)")
    assert still.sum() >= 4 and steps_still < 0.006 and kiss_still > 2 * steps_still
    assert 0.7 * true_moved < moved < 1.1 * true_moved
