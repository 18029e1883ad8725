"""Run `litmap` commands in-process (click's CliRunner: the same code path as the console script, without
a Python start-up per call) and sort every outcome into success, clean error or crash."""

from __future__ import annotations

import hashlib
import signal
import socket
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from click.testing import CliRunner

from replay.cli import main

SUCCESS, CLEAN, CRASH = "success", "clean error", "crash"


@dataclass
class Outcome:
    command: str
    mutant: str
    exit_code: int
    verdict: str
    stdout: str
    stderr: str
    why: str = ""


def classify(exit_code: int, stdout: str, stderr: str, exception: BaseException | None) -> tuple[str, str]:
    """success (exit 0), clean error (exit 2, one `litmap: error:` line last on stderr) or crash."""
    text = stdout + stderr
    if exception is not None and not isinstance(exception, SystemExit):
        return CRASH, f"{type(exception).__name__}: {exception}"
    if "Traceback" in text or "internal error" in text:
        return CRASH, "traceback or internal error in the output"
    if exit_code == 0:
        return SUCCESS, ""
    lines = [line for line in stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("litmap: error:")]
    if exit_code == 2 and len(errors) == 1 and lines[-1] == errors[0]:
        return CLEAN, ""
    return CRASH, f"exit {exit_code} with stderr {stderr[-300:]!r}"


def litmap_inprocess(*args: object) -> tuple[int, str, str, BaseException | None]:
    """`litmap ARGS` in this process: (exit code, stdout, stderr, escaped exception or None). Signal
    handlers the recorder leaves installed (as its own process needs) are put back afterwards."""
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        result = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=True)
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
    return result.exit_code, result.stdout, result.stderr, result.exception


def run(command: str, mutant: str, *args: object) -> Outcome:
    code, out, err, exc = litmap_inprocess(command, *args)
    verdict, why = classify(code, out, err, exc)
    return Outcome(command, mutant, code, verdict, out, err, why)


def digest(path: Path) -> str:
    """A hash of a file or of every file in a folder, to prove no command wrote over its input."""
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


@dataclass
class Tally:
    """Counts of success / clean error / crash per command, and the crashes themselves."""

    counts: dict[str, Counter] = field(default_factory=dict)
    crashes: list[Outcome] = field(default_factory=list)

    def add(self, outcome: Outcome) -> Outcome:
        self.counts.setdefault(outcome.command, Counter())[outcome.verdict] += 1
        if outcome.verdict == CRASH:
            self.crashes.append(outcome)
        return outcome

    def table(self) -> str:
        rows = [f"{'command':<10} {'inputs':>7} {'success':>8} {'clean error':>12} {'crash':>6}"]
        for command, c in sorted(self.counts.items()):
            rows.append(f"{command:<10} {sum(c.values()):>7} {c[SUCCESS]:>8} {c[CLEAN]:>12} {c[CRASH]:>6}")
        return "\n".join(rows)


def free_udp_ports(n: int) -> list[int]:
    """Ports free on loopback now (for rig files whose recorder may really start)."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports
