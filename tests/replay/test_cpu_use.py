"""`replay.cpu_use`: the processor time of this process's threads by job and of its child processes, as
`litmap bench replay` reports it, against what each thread and child says it used itself."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest

from replay.cpu_use import CHILDREN, NATIVE, OTHER, RERUN, TICK_S, CpuSampler, job_of

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads Linux's /proc")
SLACK_S = 3 * TICK_S  # /proc counts whole ticks


def _spin(seconds: float, used: list[float], done: threading.Event | None = None) -> None:
    start = time.thread_time()
    while time.thread_time() - start < seconds:
        sum(range(1000))
    used.append(time.thread_time() - start)
    if done is not None:
        done.wait()  # a pool's thread lives on after its work (one that ends loses its last interval)


def _spinner(name: str, seconds: float, done: threading.Event) -> tuple[threading.Thread, list[float]]:
    used: list[float] = []
    t = threading.Thread(target=_spin, args=(seconds, used, done), name=name)
    t.start()
    while not used:
        time.sleep(0.01)
    return t, used


def test_threads_are_counted_by_their_job_from_the_blocks_start():
    done = threading.Event()
    pool, before = _spinner("enhance_0", 0.3, done)  # its CPU before the block is not the block's
    try:
        with CpuSampler(every_s=0.05) as cpu:
            t0 = time.process_time()
            decoder, decoded = _spinner("decode_0", 0.4, done)
            worker, other = _spinner("worker", 0.2, done)
            process = time.process_time() - t0
    finally:
        done.set()
        for t in (pool, decoder, worker):
            t.join()
    use = cpu.use
    assert use.available
    assert use.seconds.get("frame decoding", 0.0) == pytest.approx(decoded[0], abs=SLACK_S)
    assert use.seconds.get(OTHER, 0.0) == pytest.approx(other[0], abs=SLACK_S)
    assert use.seconds.get("enhancement", 0.0) < SLACK_S
    assert use.seconds.get("main thread", 0.0) < 0.1  # it only waited
    threads = use.total_s - use.seconds.get(CHILDREN, 0.0)  # (the test session's own children aside)
    assert threads == pytest.approx(process, abs=0.08)  # every thread's time is some job's
    assert threads / use.wall_s <= 1.05  # one thread at a time ran


def test_a_child_process_is_sampled_while_it_runs():
    code = ("import time\nt = time.process_time()\nwhile time.process_time() - t < 0.5: sum(range(1000))\n"
            "print(time.process_time())\ntime.sleep(0.3)")  # it idles before it ends, as the registration does
    with CpuSampler(every_s=0.05) as cpu:
        child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        out, _ = child.communicate()
    own = float(out)  # the child's CPU since it started, interpreter start-up included
    assert cpu.use.children[child.pid] == pytest.approx(own, abs=SLACK_S)
    assert cpu.use.seconds[CHILDREN] >= cpu.use.children[child.pid]


def test_thread_names_say_the_job():
    assert job_of("MainThread") == "main thread"
    assert job_of("enhance_3") == "enhancement"
    assert job_of("decode_1") == "frame decoding"
    assert job_of("colouring_0") == "colouring and mapping"
    assert job_of("litmap-fusion_0") == "colouring and smoothing helpers"
    assert job_of("Thread-7") == OTHER
    assert job_of(None, "ChunkBatcher::c") == RERUN  # threads Python did not start, by their OS names
    assert job_of(None, "python") == NATIVE
