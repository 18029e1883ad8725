"""Fusion rate: `litmap bench fusion` (ours with and without occlusion, plain Algorithm 1, same run).

Run: `.venv/bin/python tests/bench/bench_fusion.py`.
"""

from __future__ import annotations

import sys

from replay.bench import bench_fusion, format_rows

if __name__ == "__main__":
    rows = bench_fusion(None)
    print(format_rows("== fusion ==", rows))
    sys.exit(1 if any(r.ok is False for r in rows) else 0)
