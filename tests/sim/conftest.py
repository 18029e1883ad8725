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
