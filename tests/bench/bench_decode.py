"""Decoding throughput: litmap vs velodyne-decoder's StreamDecoder on the same packets.

Run: `.venv/bin/python tests/bench/bench_decode.py` (the same as `litmap bench decode`).
"""

from __future__ import annotations

import sys

from replay.bench import SHARED_DATA, bench_decode, format_rows

if __name__ == "__main__":
    rows = bench_decode(SHARED_DATA if SHARED_DATA.exists() else None)
    print(format_rows("== decode ==", rows))
    sys.exit(1 if any(r.ok is False for r in rows) else 0)
