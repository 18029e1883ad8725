"""Measure the reliability campaign outside pytest: per command, how many mutated inputs gave a success,
a clean one-line error or a crash.

    PYTHONPATH=. python tests/reliability/measure.py [--scale N] [--seed S] [--work DIR]

`--scale 1` is the set the tests run (about 330 inputs); `--scale 6` about 2,000.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from campaign import SEED, make_bases, make_mutants, run_campaign  # noqa: E402
from runner import free_udp_ports  # noqa: E402

from recorder.sim import simulate  # noqa: E402
from replay.bench import SHARED_DATA  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scale", type=int, default=1)
    ap.add_argument("--seed", type=int, default=SEED)
    ap.add_argument("--work", type=Path, default=None, help="folder for the inputs and outputs (default: a temp dir)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        start = time.perf_counter()
        sim = work / "sim.mcap"
        if not sim.exists():
            simulate(sim, "eval", duration=0.5, seed=5, lidar="vlp16", cameras=())
        bases = make_bases(SHARED_DATA, sim, work / "bases")
        mutants = make_mutants(bases, work / "mutants", args.scale, tuple(free_udp_ports(2)), args.seed)
        campaign = run_campaign(bases, mutants, work / "outputs")
        print(f"{len(mutants)} mutated inputs (seed {args.seed}, scale {args.scale}) in "
              f"{time.perf_counter() - start:.0f} s")
        print(campaign.tally.table())
        for crash in campaign.tally.crashes[:20]:
            print(f"CRASH {crash.command} {crash.mutant}: {crash.why}")
        return 1 if campaign.tally.crashes else 0


if __name__ == "__main__":
    sys.exit(main())
