"""The `litmap` command in a subprocess, exactly as a user runs it: the one helper every test uses."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def litmap(*args: object, ok: bool | None = True, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run `litmap ARGS`; `ok=True` expects exit 0, `ok=False` a failure, `None` either. Never a traceback."""
    result = subprocess.run(_command(args), capture_output=True, text=True, cwd=ROOT, timeout=timeout)
    return _checked(result, ok)


class Started:
    """`litmap ARGS` running in the background (`litmap_started`), so that independent slow commands share
    the machine's cores; `result()` waits for it and checks it as `litmap` does."""

    def __init__(self, args: tuple[object, ...], ok: bool | None, timeout: float) -> None:
        self.args, self.ok, self.timeout = _command(args), ok, timeout
        self._proc = subprocess.Popen(self.args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        self._result: subprocess.CompletedProcess | None = None

    def result(self) -> subprocess.CompletedProcess:
        if self._result is None:
            try:
                out, err = self._proc.communicate(timeout=self.timeout)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                raise
            self._result = subprocess.CompletedProcess(self.args, self._proc.returncode, out, err)
        return _checked(self._result, self.ok)

    def stop(self) -> None:
        """Kill it if it is still running (a test that failed before waiting for it)."""
        if self._proc.poll() is None:
            self._proc.kill()
            self._proc.communicate()


def litmap_started(*args: object, ok: bool | None = True, timeout: float = 600) -> Started:
    """Start `litmap ARGS` and return at once."""
    return Started(args, ok, timeout)


def _command(args: tuple[object, ...]) -> list[str]:
    return [sys.executable, "-m", "replay.cli", *map(str, args)]


def _checked(result: subprocess.CompletedProcess, ok: bool | None) -> subprocess.CompletedProcess:
    assert "Traceback" not in result.stderr, result.stderr[-3000:]
    if ok is True:
        assert result.returncode == 0, result.stderr[-3000:]
    elif ok is False:
        assert result.returncode != 0, result.stdout[-2000:]
    return result
