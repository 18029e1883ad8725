"""The whole campaign: make the bases, mutate them with one seed, run every reading command on every
mutant in-process, and keep what each found, so the tests can check exit codes, consistency between
commands, CRC reports and untouched inputs from one run.

`python tests/reliability/measure.py` runs it outside pytest and prints the per-command table.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from bases import imported_mcap, recorder_layout, small_bag, small_pcap, small_pcapng
from mutants import Mutant, bag_mutants, mcap_mutants, pcap_mutants, pcapng_mutants, rig_mutants
from runner import CRASH, SUCCESS, Outcome, Tally, digest, run

from recorder.recording import VELODYNE_TOPIC, RecordingReader
from recorder.velodyne import assemble_scans, get_model

SEED = 20240508
COUNTS = {"pcap": 60, "pcapng": 60, "mcap": 70, "bag": 36, "rig": 12}  # per base; × scale in measure.py
COMMANDS = {"pcap": ("info", "export", "review", "import"), "pcapng": ("info", "export", "review", "import"),
            "mcap": ("info", "export", "review", "recover"), "bag": ("import",), "rig": ("record",)}
REVIEW_EVERY = 3  # review (Rerun) is the slowest command: it runs on every third mutant


@dataclass
class MutantResult:
    mutant: Mutant
    outcomes: dict[str, Outcome] = field(default_factory=dict)
    info: dict | None = None
    recovered_topics: dict[str, int] | None = None
    recovered_packets: int | None = None
    recovered_points: int | None = None
    exported_points: int | None = None
    input_unchanged: bool = True
    crc_reported: bool = False
    intact: bool | None = None  # every message identical to the base's (crc mutants)


@dataclass
class Campaign:
    results: list[MutantResult]
    tally: Tally
    bases: dict[str, Path]


def make_bases(shared: Path, sim_mcap: Path, out: Path) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    pcap = small_pcap(shared, out)
    return {"pcap": pcap, "pcapng": small_pcapng(pcap, out), "mcap-import": imported_mcap(pcap, out),
            "mcap-recorder": recorder_layout(sim_mcap, pcap, out), "bag": small_bag(shared, out)}


def make_mutants(bases: dict[str, Path], out: Path, scale: int = 1, ports: tuple[int, int] = (0, 0),
                 seed: int = SEED) -> list[Mutant]:
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    n = {k: v * scale for k, v in COUNTS.items()}
    mutants = list(pcap_mutants(bases["pcap"], out, rng, n["pcap"]))
    mutants += pcapng_mutants(bases["pcapng"], out, rng, n["pcapng"])
    mutants += mcap_mutants(bases["mcap-import"], out, rng, n["mcap"])
    mutants += mcap_mutants(bases["mcap-recorder"], out, rng, n["mcap"])
    mutants += bag_mutants(bases["bag"], out, rng, n["bag"])
    mutants += rig_mutants(out, rng, ports, n["rig"])
    return mutants


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with RecordingReader(path) as r:
        return [(m.topic, m.log_time_ns, bytes(m.data)) for m in r.messages()]


def _points(path: Path) -> tuple[int, int]:
    """(packets, points of every rotation) of a recording's /velodyne_packets, as export cuts them."""
    with RecordingReader(path) as r:
        packets, stamps = r.velodyne_packets()
    scans = assemble_scans(packets, stamps * 1e-9, get_model("VLP-16"))
    return len(packets), sum(len(s) for s in scans)


def run_campaign(bases: dict[str, Path], mutants: list[Mutant], out: Path) -> Campaign:
    tally = Tally()
    base_messages = {p: _messages(p) for k, p in bases.items() if k.startswith("mcap")}
    results = []
    for i, m in enumerate(mutants):
        res = MutantResult(m)
        before = digest(m.path)
        where = out / m.name
        where.mkdir(parents=True, exist_ok=True)
        for command in COMMANDS[m.kind]:
            if command == "review" and i % REVIEW_EVERY:
                continue
            args = {
                "info": [m.path, "--json"],
                "export": [m.path, "-o", where / "frames", "--model", "VLP-16"],
                "review": [m.path, "-o", where / "review.rrd", "--model", "VLP-16"],
                "import": [m.path, "-o", where / "imported.mcap"],
                "recover": [m.path, "-o", where / "recovered.mcap"],
                "record": ["--rig", m.path, "--out", where / "rec", "--duration", "0.3", "--status-every", "1"],
            }[command]
            res.outcomes[command] = tally.add(run(command, m.name, *args))
        _observe(res, where, base_messages)
        res.input_unchanged = digest(m.path) == before
        results.append(res)
    return Campaign(results, tally, bases)


def _observe(res: MutantResult, where: Path, base_messages: dict[Path, list]) -> None:
    """What each successful command found, for the cross-command checks."""
    info = res.outcomes.get("info")
    if info is not None and info.verdict == SUCCESS:
        res.info = json.loads(info.stdout)
    export = res.outcomes.get("export")
    if export is not None and export.verdict == SUCCESS:
        found = re.search(r"(\d+) \w+ frames, (\d+) points", export.stdout)
        res.exported_points = int(found.group(2)) if found else None
    recover = res.outcomes.get("recover")
    if recover is not None and recover.verdict == SUCCESS:
        with RecordingReader(where / "recovered.mcap") as r:
            res.recovered_topics = {t: s.message_count for t, s in r.summary().topics.items()}
        if res.recovered_topics.get(VELODYNE_TOPIC):
            res.recovered_packets, res.recovered_points = _points(where / "recovered.mcap")
        else:
            res.recovered_packets, res.recovered_points = 0, 0
    text = "".join(o.stdout + o.stderr for o in res.outcomes.values())
    res.crc_reported = "failed its CRC" in text or "does not decompress" in text
    if res.mutant.crc_damage:
        try:
            res.intact = _messages(res.mutant.path) == base_messages[res.mutant.base]
        except Exception:  # noqa: BLE001 - an unreadable mutant is simply not intact
            res.intact = False


def crashes(campaign: Campaign) -> list[Outcome]:
    return [o for r in campaign.results for o in r.outcomes.values() if o.verdict == CRASH]
