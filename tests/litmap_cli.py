"""The `litmap` command in a subprocess, exactly as a user runs it: the one helper every test uses."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def litmap(*args: object, ok: bool | None = True, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run `litmap ARGS`; `ok=True` expects exit 0, `ok=False` a failure, `None` either. Never a traceback."""
    result = subprocess.run([sys.executable, "-m", "replay.cli", *map(str, args)], capture_output=True, text=True,
                            cwd=ROOT, timeout=timeout)
    assert "Traceback" not in result.stderr, result.stderr[-3000:]
    if ok is True:
        assert result.returncode == 0, result.stderr[-3000:]
    elif ok is False:
        assert result.returncode != 0, result.stdout[-2000:]
    return result
