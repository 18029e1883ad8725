"""Where a run's processor time goes: this process's threads, grouped by the job their names say, and its
child processes (the LiDAR registration), read from Linux's /proc while the run goes on.

A replay's stages overlap (frames decode and the next scan registers while the last rotation is coloured),
so its time per stage does not say whether the machine's cores are the limit. The processor seconds of
each kind of thread, against the wall time, do: on two cores a replay keeps up with a 10 Hz LiDAR only if
everything it runs for a rotation fits in two cores' 100 ms. Threads and child processes are read every
`every_s` (a child's threads are gone once it has ended): what one did after its last reading and before
it ended is lost, at most `every_s` of a core for a pool shut down inside the run or a child that ends,
under 1 % of a 20 s replay (its pools live to the end, and its registration process idles there).
Elsewhere than Linux nothing is measured (`CpuUse.available` False).
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from fusion.enhance.runtime import THREAD_PREFIX as ENHANCE_THREADS
from fusion.parallel import THREAD_PREFIX as HELPER_THREADS
from recorder.recording.reader import CHUNK_READER_PREFIX

from .pipeline import COLOURING_THREAD_PREFIX
from .streams import DECODE_THREAD_PREFIX

PROC = Path("/proc")
# job → the prefixes of the Python thread names that do it (the `thread_name_prefix` of their pools)
JOBS = (("main thread", ("MainThread",)), ("colouring and mapping", (COLOURING_THREAD_PREFIX,)),
        ("enhancement", (ENHANCE_THREADS,)), ("frame decoding", (DECODE_THREAD_PREFIX,)),
        ("colouring and smoothing helpers", (HELPER_THREADS,)), ("reading the recording", (CHUNK_READER_PREFIX,)))
CHILDREN = "child processes (LiDAR registration)"
RERUN = "Rerun's logging threads"
RERUN_THREADS = ("file_writer", "ChunkBatcher", "RecordingStream", "tokio-rt", "jemalloc")  # their OS names
NATIVE = "libraries' own threads (OpenCV's pool and the like)"  # threads Python never named
OTHER = "other Python threads"
SAMPLER_NAME = "cpu-use-sampler"
TICK_S = 1.0 / (os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100)  # /proc's unit


def job_of(thread_name: str | None, os_name: str = "") -> str:
    """A thread's job from its Python name (None: a thread Python did not start) and its OS name."""
    if thread_name is None:
        return RERUN if os_name.startswith(RERUN_THREADS) else NATIVE
    for job, prefixes in JOBS:
        if thread_name.startswith(prefixes):
            return job
    return OTHER


@dataclass
class CpuUse:
    """Processor seconds per job, and per child process by pid, over `wall_s` seconds of wall time."""

    wall_s: float
    seconds: dict[str, float] = field(default_factory=dict)
    children: dict[int, float] = field(default_factory=dict)
    available: bool = True

    @property
    def total_s(self) -> float:
        """Every job's seconds, the children's included."""
        return sum(self.seconds.values())

    @property
    def cores_busy(self) -> float:
        """Cores kept busy on average: processor seconds over wall seconds."""
        return self.total_s / self.wall_s if self.wall_s > 0 else 0.0


def _read(path: Path) -> str | None:
    try:
        return path.read_bytes().decode(errors="replace")
    except OSError:  # the thread or process has gone
        return None


def _cpu_s(stat_path: Path) -> float | None:
    """User + system seconds from a /proc …/stat file (None when the thread or process has gone)."""
    text = _read(stat_path)
    if text is None:
        return None
    fields = text.rsplit(")", 1)[-1].split()
    return (int(fields[11]) + int(fields[12])) * TICK_S  # utime and stime: fields 14 and 15 of stat


class CpuSampler:
    """`with CpuSampler() as s: run()`, then `s.use`: the CPU of this process's threads by job and of its
    children, from the moment the block starts (what ran before is subtracted). One block per sampler."""

    def __init__(self, every_s: float = 0.2) -> None:
        self.every_s = every_s
        self.use: CpuUse | None = None
        self._available = (PROC / "self" / "task").is_dir()
        self._threads: dict[int, tuple[str, float]] = {}  # tid → (job, seconds at its last reading)
        self._children: dict[int, float] = {}  # pid → seconds at its last reading
        self._start: dict[int, float] = {}  # tid → seconds when the block began
        self._child_start: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = 0.0

    def __enter__(self) -> CpuSampler:
        self._t0 = time.perf_counter()
        if self._available:
            self._sample()
            self._start = {tid: s for tid, (_job, s) in self._threads.items()}
            self._child_start = dict(self._children)
            self._thread = threading.Thread(target=self._run, name=SAMPLER_NAME, daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        wall = time.perf_counter() - self._t0
        if self._thread is None:
            self.use = CpuUse(wall, available=False)
            return
        self._stop.set()
        self._thread.join()
        self._sample()
        seconds: dict[str, float] = {}
        for tid, (job, s) in self._threads.items():
            seconds[job] = seconds.get(job, 0.0) + s - self._start.get(tid, 0.0)
        children = {pid: s - self._child_start.get(pid, 0.0) for pid, s in self._children.items()}
        children = {pid: s for pid, s in children.items() if s > 0}
        if children:
            seconds[CHILDREN] = sum(children.values())
        self.use = CpuUse(wall, {job: s for job, s in seconds.items() if s > 0}, children)

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            self._sample()

    def _sample(self) -> None:
        names = {t.native_id: t.name for t in threading.enumerate()}
        sampler = self._thread.native_id if self._thread is not None else None
        for task in (PROC / "self" / "task").iterdir():
            tid = int(task.name)
            if tid == sampler:
                continue  # its own reading of /proc (in no job)
            s = _cpu_s(task / "stat")
            if s is not None:
                known = self._threads.get(tid)
                if tid in names:
                    job = job_of(names[tid])
                elif known is not None:
                    job = known[0]  # a native thread keeps its first job; a Python one that has just ended its own
                else:
                    job = job_of(None, (_read(task / "comm") or "").strip())
                self._threads[tid] = (job, max(s, known[1] if known else 0.0))
            for pid in map(int, (_read(task / "children") or "").split()):
                s = _cpu_s(PROC / str(pid) / "stat")  # the process's threads, all of them
                if s is not None:
                    self._children[pid] = max(s, self._children.get(pid, 0.0))
