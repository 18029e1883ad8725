"""Calibration accuracy and run times: `litmap bench calib` (20 s field-profile capture, every camera from the
nominal rig and from 5° / 10 cm off; PJLab refine; intrinsics, colour, coverage).

Run: `.venv/bin/python tests/bench/bench_calib.py` (about 15 minutes on 2 cores).
"""

from __future__ import annotations

import sys

from replay.bench import SHARED_DATA, bench_calib, format_rows

if __name__ == "__main__":
    rows = bench_calib(SHARED_DATA if SHARED_DATA.is_dir() else None)
    print(format_rows("== calib ==", rows))
    sys.exit(1 if any(r.ok is False for r in rows) else 0)
