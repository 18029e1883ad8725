"""Shared fixtures: the public test data next to the repository, and short simulated recordings.

Simulated recordings are made once per session and shared by every test folder (the simulator, the
recorder, fusion, replay), each as short as its checks allow, so the suite stays quick on 2 cores.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from replay.bench import SHARED_DATA


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data``; missing data fails under CI=true and skips (with the reason) elsewhere."""
    if not SHARED_DATA.is_dir():
        reason = f"shared test data not found at {SHARED_DATA}"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(reason)
        pytest.skip(reason)
    return SHARED_DATA


CHROMIUM = "/usr/bin/chromium"
# Debian's chromium, headless, with software WebGL (SwiftShader), and no calls home (the network is closed)
CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--headless", "--no-sandbox",
                 "--disable-gpu", "--no-first-run", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync"]


@pytest.fixture(scope="session")
def chromium():
    """Headless Chromium driven by playwright (`make test` installs both); missing, it fails under
    CI=true and skips (with the reason) elsewhere."""
    missing = [] if os.path.exists(CHROMIUM) else [f"{CHROMIUM} (Debian package chromium)"]
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        missing.append("playwright (pip install -e '.[dev]')")
    if missing:
        reason = f"browser tests need {' and '.join(missing)}"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(reason)
        pytest.skip(reason)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield browser
        browser.close()


@pytest.fixture(scope="session")
def sim_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("sim")


def _simulate(*args, **kw):
    from recorder.sim import simulate

    return simulate(*args, **kw)


@pytest.fixture(scope="session")
def light(sim_dir: Path):
    return _simulate(sim_dir / "light.mcap", "eval", lux=480, duration=1.0, seed=3)


@pytest.fixture(scope="session")
def dark(sim_dir: Path):
    return _simulate(sim_dir / "dark.mcap", "eval", lux=0.5, duration=0.5, seed=3)


@pytest.fixture(scope="session")
def walk_lidar(sim_dir: Path):
    return _simulate(sim_dir / "walk.mcap", "walk", duration=1.5, seed=1, cameras=())


@pytest.fixture(scope="session")
def walk_to_crossing_lidar(sim_dir: Path):
    """The walk's first 20 s, LiDAR only: 8 s of straight corridor, then the crossing and the turn."""
    return _simulate(sim_dir / "walk20_lidar.mcap", "walk", duration=20.0, seed=1, cameras=())


@pytest.fixture(scope="session")
def corridor_walk(sim_dir: Path):
    """The walk's first 6 s (4.7 m straight down the west corridor) at 480 lx with the two side cameras,
    which see the walls go by (the 10 s walk is `litmap bench odometry`'s)."""
    return _simulate(sim_dir / "corridor_walk.mcap", "walk", duration=6.0, seed=1, cameras=("cam_left", "cam_right"))


@pytest.fixture(scope="session")
def dual_lidar(sim_dir: Path):
    return _simulate(sim_dir / "dual.mcap", "walk", duration=0.5, seed=2, dual=True, cameras=())


@pytest.fixture(scope="session")
def walk(sim_dir: Path):
    """The walk's first second with all four cameras: the rig starts moving, so frames blur more and more."""
    return _simulate(sim_dir / "walk_cams.mcap", "walk", duration=1.0, seed=1)


@pytest.fixture(scope="session")
def calib_moving(sim_dir: Path):
    """A short calibration capture: still for 0.5 s, then the first move (two cameras)."""
    return _simulate(sim_dir / "calib.mcap", "calib", duration=1.5, seed=2, cameras=("cam_left", "cam_back"))


@pytest.fixture(scope="session")
def vlp16(sim_dir: Path):
    return _simulate(sim_dir / "vlp16.mcap", "eval", duration=0.5, seed=5, lidar="vlp16", cameras=())


@pytest.fixture(scope="session")
def dark_walk(sim_dir: Path):
    """0.5 lx, the walk's first 1.5 s, two cameras: sharp frames at the start, long-exposure blur by the end."""
    return _simulate(sim_dir / "dark_walk.mcap", "walk", lux=0.5, duration=1.5, seed=1,
                     cameras=("cam_front", "cam_left"))


@pytest.fixture(scope="session")
def clock_lidar(sim_dir: Path):
    """4 s of LiDAR whose own clock runs 0.37 s ahead and 40 ppm fast, receive stamps queueing 1 ms on
    average."""
    from recorder.sim.record import LidarClock

    return _simulate(sim_dir / "clock.mcap", "eval", duration=4.0, seed=4, cameras=(),
                     clock=LidarClock(0.37, 40.0, 1e-3))


# ---------------------------------------------------------------------------------------- field profile


def _field(**parts):
    from recorder.sim.profile import FIELD, with_changes

    return with_changes(FIELD, **parts) if parts else FIELD


@pytest.fixture(scope="session")
def field_light(sim_dir: Path):
    """Half a second of the field profile's evaluation at 480 lx, four webcams (mains flicker on)."""
    return _simulate(sim_dir / "field_light.mcap", "eval", lux=480, duration=0.5, seed=3, profile=_field())


@pytest.fixture(scope="session")
def field_dark(sim_dir: Path):
    """A second at 0.5 lx: long enough for a few frames at the webcams' slowest frame rates."""
    return _simulate(sim_dir / "field_dark.mcap", "eval", lux=0.5, duration=1.0, seed=3, profile=_field())


@pytest.fixture(scope="session")
def field_steady(sim_dir: Path):
    """Steady lamps (no mains flicker), two webcams, for the photometric checks."""
    return _simulate(sim_dir / "field_steady.mcap", "eval", lux=480, duration=0.2, seed=3,
                     cameras=("cam_front", "cam_back"), profile=_field(light={"mains_hz": 0.0}))


@pytest.fixture(scope="session")
def field_timing(sim_dir: Path):
    """Three seconds of one webcam with raised drop and repeat rates, for stamp statistics."""
    return _simulate(sim_dir / "field_timing.mcap", "eval", lux=480, duration=3.0, seed=4, cameras=("cam_right",),
                     profile=_field(camera={"drop_rate": 0.06, "dup_rate": 0.04}))


@pytest.fixture(scope="session")
def field_dark_walk(sim_dir: Path):
    """The walk's first 2 s at 0.5 lx on the field profile, the two side webcams: noisy, slow, blurred."""
    return _simulate(sim_dir / "field_dark_walk.mcap", "walk", lux=0.5, duration=2.0, seed=1,
                     cameras=("cam_left", "cam_right"), profile=_field())


@pytest.fixture(scope="session")
def field_lidar_flat(sim_dir: Path):
    """The field LiDAR in a tunnel with flat walls (box profile, no relief), LiDAR only."""
    return _simulate(sim_dir / "field_lidar_flat.mcap", "eval", duration=0.5, seed=3, cameras=(),
                     profile=_field(scene={"tunnel": "box", "relief_m": 0.0, "floor_relief_m": 0.0}))


@pytest.fixture(scope="session")
def field_walk_lidar(sim_dir: Path):
    """The field walk's LiDAR (a person walking towards the trolley), LiDAR only."""
    return _simulate(sim_dir / "field_walk_lidar.mcap", "walk", duration=1.0, seed=1, cameras=(),
                     profile=_field())
