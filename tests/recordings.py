"""The suite's simulated recordings, made once per session and ahead of need.

Making them is most of the suite's set-up (a 6 s walk with two cameras takes 45 s), while many tests leave
a core idle (a command-line call, a recorder fed at the sensor's real rate). So at the start of a session a
process at the lowest priority (nice 19: it runs only on a core nothing else wants) makes the recordings
the collected tests will ask for, in the order they will ask. A fixture takes its recording's lock: made
already, it is read back; being made, the fixture waits for it; not started, the fixture makes it itself.
The recording is the same whichever process made it (the simulator is deterministic).
"""

from __future__ import annotations

import fcntl
import multiprocessing as mp
import os
import pickle
import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

# fixture name: (file name, simulate()'s arguments), except that `field` holds the field profile's changes
# and `clock` a LidarClock's fields: both are built where the recording is made, so that collecting the
# tests does not import the simulator
RECORDINGS: dict[str, tuple[str, dict[str, Any]]] = {
    "light": ("light.mcap", dict(scenario="eval", lux=480, duration=1.0, seed=3)),
    "dark": ("dark.mcap", dict(scenario="eval", lux=0.5, duration=0.5, seed=3)),
    "walk_lidar": ("walk.mcap", dict(scenario="walk", duration=1.5, seed=1, cameras=())),
    "walk_to_crossing_lidar": ("walk20_lidar.mcap", dict(scenario="walk", duration=20.0, seed=1, cameras=())),
    "corridor_walk": ("corridor_walk.mcap", dict(scenario="walk", duration=6.0, seed=1,
                                                 cameras=("cam_left", "cam_right"))),
    "dual_lidar": ("dual.mcap", dict(scenario="walk", duration=0.5, seed=2, dual=True, cameras=())),
    "walk": ("walk_cams.mcap", dict(scenario="walk", duration=1.0, seed=1)),
    "calib_moving": ("calib.mcap", dict(scenario="calib", duration=1.5, seed=2, cameras=("cam_left", "cam_back"))),
    "capture7": ("calib7.mcap", dict(scenario="calib", duration=7.0, seed=2, cameras=("cam_front", "cam_left"))),
    "vlp16": ("vlp16.mcap", dict(scenario="eval", duration=0.5, seed=5, lidar="vlp16", cameras=())),
    "dark_walk": ("dark_walk.mcap", dict(scenario="walk", lux=0.5, duration=1.5, seed=1,
                                         cameras=("cam_front", "cam_left"))),
    "clock_lidar": ("clock.mcap", dict(scenario="eval", duration=4.0, seed=4, cameras=(),
                                       clock=(0.37, 40.0, 1e-3))),
    "field_light": ("field_light.mcap", dict(scenario="eval", lux=480, duration=0.5, seed=3, field={})),
    "field_dark": ("field_dark.mcap", dict(scenario="eval", lux=0.5, duration=1.0, seed=3, field={})),
    "field_steady": ("field_steady.mcap", dict(scenario="eval", lux=480, duration=0.2, seed=3,
                                               cameras=("cam_front", "cam_back"),
                                               field={"light": {"mains_hz": 0.0}})),
    "field_timing": ("field_timing.mcap", dict(scenario="eval", lux=480, duration=3.0, seed=4, cameras=("cam_right",),
                                               field={"camera": {"drop_rate": 0.06, "dup_rate": 0.04}})),
    "field_dark_walk": ("field_dark_walk.mcap", dict(scenario="walk", lux=0.5, duration=2.0, seed=1,
                                                     cameras=("cam_left", "cam_right"), field={})),
    "field_lidar_flat": ("field_lidar_flat.mcap", dict(
        scenario="eval", duration=0.5, seed=3, cameras=(),
        field={"scene": {"tunnel": "box", "relief_m": 0.0, "floor_relief_m": 0.0}})),
    "field_walk": ("field_walk.mcap", dict(scenario="walk", lux=480, duration=2.5, seed=1,
                                           cameras=("cam_left", "cam_right"), field={})),
    "field_walk_lidar": ("field_walk_lidar.mcap", dict(scenario="walk", duration=1.0, seed=1, cameras=(),
                                                       field={})),
}


def _arguments(spec: dict[str, Any]) -> dict[str, Any]:
    """`simulate`'s arguments of a table entry."""
    from recorder.sim.profile import FIELD, with_changes
    from recorder.sim.record import LidarClock

    kw = dict(spec)
    if "field" in kw:
        parts = kw.pop("field")
        kw["profile"] = with_changes(FIELD, **parts) if parts else FIELD
    if "clock" in kw:
        kw["clock"] = LidarClock(*kw["clock"])
    return kw


PREFETCH_NAME = "litmap-test-recordings"  # the making-ahead process, a child of the test session


@contextmanager
def _locked(sim_dir: Path, name: str, wait: bool = True) -> Iterator[Path | None]:
    """The recording's lock held; yields where its result is kept once made (None, without `wait`, when
    another process holds the lock)."""
    with open(sim_dir / f"{name}.lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield None
            return
        try:
            yield sim_dir / f"{name}.result"
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _make(sim_dir: Path, name: str, kept: Path):
    from recorder.recording.output import replacing
    from recorder.sim import simulate

    file, spec = RECORDINGS[name]
    result = simulate(sim_dir / file, **_arguments(spec))
    with replacing(kept) as partial:
        partial.write_bytes(pickle.dumps(result))
    return result


def recording(sim_dir: Path, name: str):
    """The session's recording `name` (a `SimResult`), made here unless it was made or is being made."""
    with _locked(sim_dir, name) as kept:
        assert kept is not None
        if kept.is_file():
            return pickle.loads(kept.read_bytes())
        began = time.monotonic()
        result = _make(sim_dir, name, kept)
        with open(sim_dir / "prefetch.log", "a") as log:
            log.write(f"{'':7} {name}: made by the test that needed it, in {time.monotonic() - began:.1f} s\n")
        return result


def _stop(_signum: int, _frame: Any) -> None:
    raise SystemExit(0)  # the simulator's `finally` closes its camera processes


def _prefetch(sim_dir: Path, names: list[str]) -> None:
    """Makes `names` in order, writing what it did to `prefetch.log` (seconds since its start); a recording
    a test is making already is left to it."""
    os.nice(19)
    signal.signal(signal.SIGTERM, _stop)
    start = time.monotonic()
    with open(sim_dir / "prefetch.log", "a", buffering=1) as log:
        for fd in (1, 2):  # its output, and its camera processes', is not a test's captured output
            os.dup2(log.fileno(), fd)
        for name in names:
            with _locked(sim_dir, name, wait=False) as kept:
                if kept is None or kept.is_file():
                    log.write(f"{time.monotonic() - start:7.1f} {name}: made by a test\n")
                    continue
                began = time.monotonic()
                try:
                    _make(sim_dir, name, kept)
                except Exception as err:  # the fixture makes it again and reports the error itself
                    log.write(f"{began - start:7.1f} {name}: failed ({err})\n")
                    continue
                log.write(f"{began - start:7.1f} {name}: made in {time.monotonic() - began:.1f} s\n")


def start_prefetch(sim_dir: Path, items: list) -> mp.process.BaseProcess | None:
    """A lowest-priority process making the recordings `items` (the collected tests) use, first needed
    first; None when they use none."""
    names = list(dict.fromkeys(n for item in items for n in getattr(item, "fixturenames", ()) if n in RECORDINGS))
    if not names:
        return None
    # not a daemon: the simulator starts processes of its own
    proc = mp.get_context("spawn").Process(target=_prefetch, args=(sim_dir, names), name=PREFETCH_NAME)
    proc.start()
    return proc
