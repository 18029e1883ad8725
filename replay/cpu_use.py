"""Where a run's processor time goes: this process's threads, grouped by the job their names say, and its
child processes (the LiDAR registration), read from Linux's /proc while the run goes on.

A replay's stages overlap (frames decode and the next scan registers while the last rotation is coloured),
so its time per stage does not say whether the machine's cores are the limit. The processor seconds of
each kind of thread, against the wall time, do: on two cores a replay keeps up with a 10 Hz LiDAR only if
everything it runs for a rotation fits in 2 × 100 ms of CPU. A child process's threads are gone once it
has ended, so they are sampled while it runs (every `every_s`); the last interval before a child ends is
lost, which a child that idles at the end (the registration waits for the next scan) does not mind.
Elsewhere than Linux nothing is measured (`CpuUse.available` False).
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

PROC = Path("/proc")
# job → the prefixes of the Python thread names that do it (`thread_name_prefix` of their pools)
JOBS = (("main thread", ("MainThread",)), ("enhancement", ("enhance",)), ("frame decoding", ("decode",)),
        ("colouring and smoothing helpers", ("litmap-fusion",)))
CHILDREN = "child processes (LiDAR registration)"
RERUN = "Rerun's logging threads"
RERUN_THREADS = ("file_writer", "ChunkBatcher", "RecordingStream", "tokio-rt", "jemalloc")  # their OS names
NATIVE = "libraries' own threads (OpenCV's pool and the like)"  # threads Python never named
OTHER = "other Python threads"
SAMPLER_NAME = "cpu-use-sampler"


def job_of(thread_name: str | None, os_name: str = "python") -> str:
    """A thread's job from its Python name (None: a thread Python did not start) and its OS name."""
    if thread_name is None:
        return RERUN if os_name.startswith(RERUN_THREADS) else NATIVE
    for job, prefixes in JOBS:
        if thread_name.startswith(prefixes):
            return job
    return OTHER


@dataclass
class CpuUse:
    """Processor seconds per job over `wall_s` seconds of wall time."""

    wall_s: float
    seconds: dict[str, float] = field(default_factory=dict)
    available: bool = True

    @property
    def total_s(self) -> float:
        return sum(self.seconds.values())

    @property
    def cores_busy(self) -> float:
        """Cores kept busy on average: processor seconds over wall seconds."""
        return self.total_s / self.wall_s if self.wall_s > 0 else 0.0


def _cpu_s(stat_path: Path, tick: float) -> float | None:
    """User + system seconds from a /proc …/stat file (None when the thread or process has gone)."""
    try:
        fields = stat_path.read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / tick  # utime, stime (fields 14 and 15 of stat)


def _os_name(task: Path) -> str:
    try:
        return (task / "comm").read_text().strip()
    except OSError:
        return ""


class CpuSampler:
    """`with CpuSampler() as s: run()`, then `s.use`: the CPU of this process's threads by job and of its
    children, from the moment the block starts (what ran before is subtracted)."""

    def __init__(self, every_s: float = 0.2) -> None:
        self.every_s = every_s
        self.use: CpuUse | None = None
        self._tick = float(os.sysconf("SC_CLK_TCK")) if hasattr(os, "sysconf") else 100.0
        self._threads: dict[int, tuple[str, float]] = {}  # tid → (job, seconds at the last sample)
        self._children: dict[int, float] = {}  # pid → seconds at the last sample
        self._start: dict[int, float] = {}  # tid → seconds when the block began (threads that ran before)
        self._child_start: dict[int, float] = {}  # the same for child processes
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._available = (PROC / "self" / "task").is_dir()

    def __enter__(self) -> CpuSampler:
        self._t0 = time.perf_counter()
        if self._available:
            self._sample()
            self._start = {tid: s for tid, (_job, s) in self._threads.items()}
            self._child_start = dict(self._children)
            self._thread = threading.Thread(target=self._run, name=SAMPLER_NAME, daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        wall = time.perf_counter() - self._t0
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._sample()
        seconds: dict[str, float] = {}
        for tid, (job, s) in self._threads.items():
            seconds[job] = seconds.get(job, 0.0) + s - self._start.get(tid, 0.0)
        children = sum(s - self._child_start.get(pid, 0.0) for pid, s in self._children.items())
        if children > 0:
            seconds[CHILDREN] = children
        self.use = CpuUse(wall, {job: s for job, s in seconds.items() if s > 0}, self._available)

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            self._sample()

    def _sample(self) -> None:
        names = {t.native_id: t.name for t in threading.enumerate()}
        sampler = self._thread.native_id if self._thread is not None else None
        for task in (PROC / "self" / "task").iterdir():
            tid = int(task.name)
            if tid == sampler:
                continue  # the sampler's own reading of /proc
            s = _cpu_s(task / "stat", self._tick)
            if s is not None:
                known = self._threads.get(tid)
                if known and tid not in names:
                    job = known[0]  # (a Python thread that has just ended keeps the job it had)
                else:
                    job = job_of(names.get(tid), _os_name(task))
                self._threads[tid] = (job, max(s, known[1] if known else 0.0))
            try:
                children = (task / "children").read_text().split()
            except OSError:
                children = []
            for pid in map(int, children):
                s = _cpu_s(PROC / str(pid) / "stat", self._tick)  # the process's threads, all of them
                if s is not None:
                    self._children[pid] = max(s, self._children.get(pid, 0.0))
