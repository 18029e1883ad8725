"""Corridor odometry against KISS-ICP alone: `litmap bench odometry` (10 s straight walks at 480 lx on both profiles
and at 0.5 lx, the 20 s walk through the crossing; ATE, drift and time per scan of each).

Run: `.venv/bin/python tests/bench/bench_odometry.py [SCENARIO ...]` (about 20 minutes on 2 cores, most of it
simulating the walks).
"""

from __future__ import annotations

import sys

from replay.bench import format_rows
from replay.bench_odometry import SCENARIOS, bench_odometry

if __name__ == "__main__":
    chosen = tuple(a for a in sys.argv[1:]) or tuple(SCENARIOS)
    rows = bench_odometry(None, scenarios=chosen)
    print(format_rows("== odometry ==", rows))
    sys.exit(1 if any(r.ok is False for r in rows) else 0)
