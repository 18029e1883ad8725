"""Shared fixtures: the public test data next to the repository, and short simulated recordings.

Simulated recordings are made once per session and shared by every test folder (the simulator, the
recorder, fusion, replay), each as short as its checks allow, so the suite stays quick on 2 cores; they are
made ahead of need on an idle core (`recordings.py`, where their arguments are).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from recordings import recording, start_prefetch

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


@pytest.fixture(scope="session", autouse=True)
def recordings_ahead(sim_dir: Path, request: pytest.FixtureRequest):
    """The session's recordings made ahead of need on an idle core (`recordings.py`)."""
    proc = start_prefetch(sim_dir, request.session.items)
    yield
    if proc is not None:
        proc.terminate()  # it closes its camera processes on the way out
        proc.join(30)
        if proc.is_alive():
            proc.kill()


@pytest.fixture(scope="session")
def light(sim_dir: Path):
    return recording(sim_dir, "light")


@pytest.fixture(scope="session")
def dark(sim_dir: Path):
    return recording(sim_dir, "dark")


@pytest.fixture(scope="session")
def walk_lidar(sim_dir: Path):
    return recording(sim_dir, "walk_lidar")


@pytest.fixture(scope="session")
def walk_to_crossing_lidar(sim_dir: Path):
    """The walk's first 20 s, LiDAR only: 8 s of straight corridor, then the crossing and the turn."""
    return recording(sim_dir, "walk_to_crossing_lidar")


@pytest.fixture(scope="session")
def corridor_walk(sim_dir: Path):
    """The walk's first 6 s (4.7 m straight down the west corridor) at 480 lx with the two side cameras,
    which see the walls go by (the 10 s walk is `litmap bench odometry`'s)."""
    return recording(sim_dir, "corridor_walk")


@pytest.fixture(scope="session")
def dual_lidar(sim_dir: Path):
    return recording(sim_dir, "dual_lidar")


@pytest.fixture(scope="session")
def walk(sim_dir: Path):
    """The walk's first second with all four cameras: the rig starts moving, so frames blur more and more."""
    return recording(sim_dir, "walk")


@pytest.fixture(scope="session")
def calib_moving(sim_dir: Path):
    """A short calibration capture: still for 0.5 s, then the first move (two cameras)."""
    return recording(sim_dir, "calib_moving")


@pytest.fixture(scope="session")
def vlp16(sim_dir: Path):
    return recording(sim_dir, "vlp16")


@pytest.fixture(scope="session")
def dark_walk(sim_dir: Path):
    """0.5 lx, the walk's first 1.5 s, two cameras: sharp frames at the start, long-exposure blur by the end."""
    return recording(sim_dir, "dark_walk")


@pytest.fixture(scope="session")
def clock_lidar(sim_dir: Path):
    """4 s of LiDAR whose own clock runs 0.37 s ahead and 40 ppm fast, receive stamps queueing 1 ms on
    average."""
    return recording(sim_dir, "clock_lidar")


# ---------------------------------------------------------------------------------------- field profile


@pytest.fixture(scope="session")
def field_light(sim_dir: Path):
    """Half a second of the field profile's evaluation at 480 lx, four webcams (mains flicker on)."""
    return recording(sim_dir, "field_light")


@pytest.fixture(scope="session")
def field_dark(sim_dir: Path):
    """A second at 0.5 lx: long enough for a few frames at the webcams' slowest frame rates."""
    return recording(sim_dir, "field_dark")


@pytest.fixture(scope="session")
def field_steady(sim_dir: Path):
    """Steady lamps (no mains flicker), two webcams, for the photometric checks."""
    return recording(sim_dir, "field_steady")


@pytest.fixture(scope="session")
def field_timing(sim_dir: Path):
    """Three seconds of one webcam with raised drop and repeat rates, for stamp statistics."""
    return recording(sim_dir, "field_timing")


@pytest.fixture(scope="session")
def field_dark_walk(sim_dir: Path):
    """The walk's first 2 s at 0.5 lx on the field profile, the two side webcams: noisy, slow, blurred."""
    return recording(sim_dir, "field_dark_walk")


@pytest.fixture(scope="session")
def field_walk(sim_dir: Path):
    """The walk's first 2.5 s at 480 lx on the field profile, the two side webcams (their stamps 20–70 ms
    late): for the cameras' latency."""
    return recording(sim_dir, "field_walk")


@pytest.fixture(scope="session")
def field_lidar_flat(sim_dir: Path):
    """The field LiDAR in a tunnel with flat walls (box profile, no relief), LiDAR only."""
    return recording(sim_dir, "field_lidar_flat")


@pytest.fixture(scope="session")
def field_walk_lidar(sim_dir: Path):
    """The field walk's LiDAR (a person walking towards the trolley), LiDAR only."""
    return recording(sim_dir, "field_walk_lidar")
