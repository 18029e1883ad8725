"""KISS-ICP's registration in a process of its own: the same poses as in this one, and a clear error when
that process dies."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from mapping.odometry import Odometry, OdometryConfig
from mapping.registration import RegistrationError
from recorder.sim import default_rig
from replay.streams import RecordingStreams


def _poses(mcap, own_process: bool) -> list[np.ndarray]:
    streams = RecordingStreams(mcap, default_rig(1).rig)
    odometry = Odometry(OdometryConfig(), streams.rig.cameras, own_process=own_process)
    try:
        for rotation in streams.rotations(resolved=False):
            odometry.register(rotation.scan, lambda r=rotation: r.resolve().motion_frames)
    finally:
        odometry.close()
    return odometry.trajectory.poses


def test_its_own_process_gives_the_same_poses(walk):
    """To 1e-9: KISS-ICP's sums over threads are not bit for bit from run to run even in one process."""
    here, there = _poses(walk.mcap, False), _poses(walk.mcap, True)
    assert len(here) == len(there) >= 9
    assert max(np.abs(a - b).max() for a, b in zip(here, there)) < 1e-9
    assert np.linalg.norm(here[-1][:3, 3]) > 0.01  # the rig moved: the poses say something


def test_a_dead_registration_process_is_one_clear_error(walk):
    streams = RecordingStreams(walk.mcap, default_rig(1).rig)
    odometry = Odometry(OdometryConfig(), (), own_process=True)
    rotations = streams.rotations()
    odometry.register(next(rotations).scan)
    os.kill(odometry.registration._process.pid, signal.SIGKILL)
    odometry.registration._process.wait(5)
    with pytest.raises(RegistrationError, match="registration process stopped"):
        odometry.register(next(rotations).scan)
    odometry.close()
    rotations.close()


def test_a_scan_registered_for_its_pose_alone_gives_what_it_constrains_when_asked(walk):
    """A hold's check registers its scan for the pose alone (no normals); asked afterwards, the process gives
    what the scan constrains, as a registration asked for both at once does, in this process or its own."""
    from mapping.registration import LidarRegistration, RegistrationProcess

    scans = [r.scan for _, r in zip(range(3), RecordingStreams(walk.mcap, default_rig(1).rig).rotations())]
    config = OdometryConfig()
    answers = {}
    for kind in (LidarRegistration, RegistrationProcess):
        for split in (False, True):
            registration = kind(config.kiss(), config.icp_iterations_with_cameras)
            try:
                for scan in scans:
                    registration.begin(scan.xyz, scan.time, False, constraints=not split)
                    aligned = registration.result()
                    assert (aligned.constraints is None) == split
                    constraints = registration.constraints() if split else aligned.constraints
                    registration.commit(aligned.pose)
            finally:
                registration.close()
            answers[kind.__name__, split] = (aligned.pose, constraints)
    (pose, want), *others = answers.values()
    assert want.points > 100
    for other_pose, got in others:
        assert np.abs(other_pose - pose).max() < 1e-9 and got.points == want.points
        assert np.allclose(got.shares, want.shares, atol=1e-12) and np.allclose(got.directions, want.directions)
