"""Spreading one large frame's colouring over the machine's cores.

Every kernel of the colouring stage releases the GIL (`nogil=True`), so plain threads run them side by
side: the rings of the ring pass, the cameras' projections and depth buffers, the cameras' sampling. A
VLP-16 rotation (30,000 points) stays on one core: a replay colours one rotation while the other core
decodes, enhances and maps, and DESIGN.md's rotation target is for one core. A larger frame (a 64-beam
scan, merged rotations) uses every core it may.
"""

from __future__ import annotations

import functools
import math
import os
import threading
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TypeVar

import numpy as np

PARALLEL_MIN_POINTS = 60_000  # frames with fewer points (a VLP-16 rotation: 30,000) use one core
MAX_WORKERS = 4
THREAD_PREFIX = "litmap-fusion"  # the pool's threads' names
CGROUP_ROOT = Path("/sys/fs/cgroup")
OWN_GROUPS = Path("/proc/self/cgroup")

T = TypeVar("T")
R = TypeVar("R")
_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()


def available_cores(cgroup_root: Path = CGROUP_ROOT, own_groups: Path = OWN_GROUPS) -> int:
    """Cores this process may run on: its affinity mask, not the machine's count, and no more than its
    control groups' CPU quota allows (in a container started with `--cpus 2` on a 16-core computer both the
    count and the mask say 16)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    quota = cgroup_cpu_quota(cgroup_root, own_groups)
    return max(1, min(cores, math.ceil(quota)) if quota is not None else cores)


@functools.cache
def cgroup_cpu_quota(root: Path = CGROUP_ROOT, own_groups: Path = OWN_GROUPS) -> float | None:
    """The CPUs' worth of time this process's control group and the groups above it may use, the least of
    their quotas (cgroup v2's `cpu.max`, v1's CFS quota); None when none is limited or none is readable.
    `own_groups` (/proc/self/cgroup) says where the process's group lies under `root`; in a container with
    its own cgroup namespace that is `root` itself."""
    quotas = [q for d in _cgroup_dirs(root, own_groups) if (q := _quota_of(d)) is not None]
    return min(quotas) if quotas else None


def _cgroup_dirs(root: Path, own_groups: Path) -> list[Path]:
    """The folders of this process's cpu control group and of every group above it."""
    try:
        lines = own_groups.read_text().splitlines()
    except OSError:
        lines = []
    dirs = []
    for line in lines:  # "0::/path" (v2) or "4:cpu,cpuacct:/path" (v1)
        fields = line.split(":", 2)
        if len(fields) != 3:
            continue
        _id, controllers, path = fields
        if controllers and "cpu" not in controllers.split(","):
            continue  # a v1 hierarchy of another controller
        base = root / "cpu" if controllers else root
        rel = Path(path.strip().lstrip("/"))
        dirs += [base / rel, *(base / parent for parent in rel.parents)]
    return dirs or [root, root / "cpu"]


def _quota_of(group: Path) -> float | None:
    """One group's CPU quota in CPUs, None when unlimited or not there."""
    try:
        quota, period = (group / "cpu.max").read_text().split()[:2]  # v2: "max 100000" or "200000 100000"
    except (OSError, ValueError):
        try:  # v1: a quota of -1 when unlimited
            quota = (group / "cpu.cfs_quota_us").read_text().strip()
            period = (group / "cpu.cfs_period_us").read_text().strip()
        except OSError:
            return None
    try:
        q, p = float(quota), float(period)
    except ValueError:  # "max"
        return None
    return q / p if q > 0 and p > 0 else None


def workers_for(points: int, workers: int | None = None) -> int:
    """How many threads colour a frame of `points`: `workers` when given, else one below
    `PARALLEL_MIN_POINTS` and every available core (at most `MAX_WORKERS`) from there."""
    if workers is not None:
        return max(1, int(workers))
    return 1 if points < PARALLEL_MIN_POINTS else min(MAX_WORKERS, available_cores())


def run_all(fn: Callable[[T], R], items: Iterable[T], workers: int) -> list[R]:
    """`[fn(item) for item in items]`, the items dealt out to `workers` threads when more than one (this
    thread takes the first share; results in the items' order)."""
    items = list(items)
    workers = min(workers, len(items))
    if workers <= 1:
        return [fn(item) for item in items]
    out: list = [None] * len(items)

    def share(k: int) -> None:
        for i in range(k, len(items), workers):
            out[i] = fn(items[i])

    global _POOL
    with _POOL_LOCK:
        if _POOL is None or _POOL._max_workers < workers - 1:  # noqa: SLF001 - grown only when asked for more
            _POOL = ThreadPoolExecutor(max_workers=workers - 1, thread_name_prefix=THREAD_PREFIX)
        pool = _POOL
    others = [pool.submit(share, k) for k in range(1, workers)]
    share(0)
    for f in others:
        f.result()
    return out


def split_even(weights: list[int], parts: int) -> list[tuple[int, int]]:
    """At most `parts` consecutive ranges [a, b) of the items whose summed weights are about equal (each cut
    where the running sum comes nearest its share; empty ranges dropped): the rings of a frame shared
    between threads by their point counts."""
    if not weights:
        return []
    cum = np.concatenate([[0], np.cumsum(weights)])
    total = cum[-1]
    if parts <= 1 or total == 0:
        return [(0, len(weights))]
    cuts = [0]
    for k in range(1, parts):
        i = int(np.abs(cum - total * k / parts).argmin())
        cuts.append(max(i, cuts[-1]))
    cuts.append(len(weights))
    return [(lo, hi) for lo, hi in zip(cuts[:-1], cuts[1:]) if hi > lo]


def split_range(n: int, parts: int) -> list[tuple[int, int]]:
    """`parts` consecutive ranges [a, b) covering 0..n, about equal (one when `parts` ≤ 1)."""
    parts = max(1, min(parts, n))
    edges = [n * k // parts for k in range(parts + 1)]
    return list(zip(edges[:-1], edges[1:]))
