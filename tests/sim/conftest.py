"""Short simulated recordings shared by the simulator tests (1 s, so the suite stays quick on 2 cores)."""

from __future__ import annotations

from pathlib import Path

import pytest

from recorder.sim import simulate


@pytest.fixture(scope="session")
def sim_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("sim")


@pytest.fixture(scope="session")
def light(sim_dir: Path):
    return simulate(sim_dir / "light.mcap", "eval", lux=480, duration=1.0, seed=3)


@pytest.fixture(scope="session")
def dark(sim_dir: Path):
    return simulate(sim_dir / "dark.mcap", "eval", lux=0.5, duration=0.5, seed=3)


@pytest.fixture(scope="session")
def walk_lidar(sim_dir: Path):
    return simulate(sim_dir / "walk.mcap", "walk", duration=1.5, seed=1, cameras=())


@pytest.fixture(scope="session")
def dual_lidar(sim_dir: Path):
    return simulate(sim_dir / "dual.mcap", "walk", duration=0.5, seed=2, dual=True, cameras=())


@pytest.fixture(scope="session")
def walk(sim_dir: Path):
    """The walk's first second with all four cameras: the rig starts moving, so frames blur more and more."""
    return simulate(sim_dir / "walk_cams.mcap", "walk", duration=1.0, seed=1)


@pytest.fixture(scope="session")
def calib_moving(sim_dir: Path):
    """A short calibration capture: still for 0.5 s, then the first move (two cameras)."""
    return simulate(sim_dir / "calib.mcap", "calib", duration=1.5, seed=2, cameras=("cam_left", "cam_back"))


@pytest.fixture(scope="session")
def vlp16(sim_dir: Path):
    return simulate(sim_dir / "vlp16.mcap", "eval", duration=0.5, seed=5, lidar="vlp16", cameras=())
