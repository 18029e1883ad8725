"""Every reading command on a few hundred seeded mutants of real captures, a ROS 2 bag, recordings and rig
files: exit 0 or 2 only, never a traceback; every message `recover` finds is found by `info` and `export`;
a CRC failure is always reported; no command writes over its input; truncation keeps every packet before
the cut; damage inside a capture is skipped, not taken for the end."""

from __future__ import annotations

import shutil
import struct
from pathlib import Path

import pytest
from campaign import Campaign, crashes
from litmap_cli import litmap
from mutants import RIG_VALUES, pcap_records
from runner import CLEAN, SUCCESS, run

from recorder.imports import ImportReport
from recorder.imports.pcap import velodyne_packets
from recorder.recording import VELODYNE_TOPIC

DATA_FRAME, POSITION_FRAME = 14 + 20 + 8 + 1206, 14 + 20 + 8 + 512  # Ethernet, IPv4, UDP, payload


def test_no_command_crashes(campaign: Campaign) -> None:
    print("\n" + campaign.tally.table())
    assert len(campaign.results) >= 300
    assert crashes(campaign) == [], "\n".join(f"{o.command} {o.mutant}: {o.why}" for o in crashes(campaign)[:10])
    codes = {o.exit_code for r in campaign.results for o in r.outcomes.values()}
    assert codes <= {0, 2}
    for command in ("info", "export", "review", "import", "recover", "record"):
        counts = campaign.tally.counts[command]
        assert counts[SUCCESS] + counts[CLEAN] == sum(counts.values()) > 0, command


def test_every_command_ran_on_every_kind(campaign: Campaign) -> None:
    kinds = {(r.mutant.kind, c) for r in campaign.results for c in r.outcomes}
    for kind, command in [("pcap", "import"), ("pcapng", "export"), ("mcap", "recover"), ("mcap", "info"),
                          ("bag", "import"), ("rig", "record"), ("pcap", "review"), ("mcap", "review")]:
        assert (kind, command) in kinds


def test_no_command_writes_over_its_input(campaign: Campaign) -> None:
    changed = [r.mutant.name for r in campaign.results if not r.input_unchanged]
    assert changed == []


def test_what_recover_finds_info_and_export_find(campaign: Campaign) -> None:
    checked = 0
    for r in campaign.results:
        if r.mutant.kind != "mcap" or r.recovered_topics is None:
            continue
        assert r.info is not None, f"{r.mutant.name}: recover read it, info did not: {r.outcomes['info'].stderr}"
        info_topics = {t: v["messages"] for t, v in r.info["topics"].items()}
        assert info_topics == r.recovered_topics, r.mutant.name
        lidar = r.info["lidar"]
        assert lidar["packets"] + lidar["invalid_packets"] == r.recovered_packets, r.mutant.name
        if r.recovered_packets:
            assert r.exported_points == r.recovered_points, r.mutant.name
        checked += 1
    assert checked >= 100


def test_crc_failures_are_always_reported(campaign: Campaign) -> None:
    damaged = [r for r in campaign.results if r.mutant.crc_damage]
    assert len(damaged) >= 20
    altered = [r for r in damaged if not r.intact]
    assert len(altered) >= len(damaged) // 2
    for r in altered:
        assert r.crc_reported, f"{r.mutant.name}: altered chunk not reported"
        assert r.info is not None and r.info["damaged"], r.mutant.name
        assert "was finalised and every chunk passed" not in r.outcomes["recover"].stdout


def test_rig_values_are_refused_naming_file_and_field(campaign: Campaign) -> None:
    named = [r for r in campaign.results if r.mutant.kind == "rig" and r.mutant.notes.get("must_fail")]
    assert len(named) == len(RIG_VALUES) + 1
    for r in named:
        outcome = r.outcomes["record"]
        assert outcome.verdict == CLEAN, (r.mutant.name, outcome.stderr)
        line = outcome.stderr.strip().splitlines()[-1]
        assert str(r.mutant.path) in line
        if "field" in r.mutant.notes:
            assert f".{r.mutant.notes['field']}:" in line, line


def test_truncated_captures_keep_every_packet_before_the_cut(campaign: Campaign) -> None:
    base = campaign.bases["pcap"]
    records = pcap_records(base.read_bytes())
    full = [p for _, p, _ in velodyne_packets(base, ImportReport(str(base), ""))]
    assert len(full) == sum(1 for _, incl in records if incl in (DATA_FRAME, POSITION_FRAME))
    checked = 0
    for r in campaign.results:
        if r.mutant.kind != "pcap" or "truncate" not in r.mutant.name:
            continue
        size = r.mutant.path.stat().st_size
        complete = [incl for pos, incl in records if pos + 16 + incl <= size]
        expected = sum(1 for incl in complete if incl in (DATA_FRAME, POSITION_FRAME))  # Velodyne records
        report = ImportReport(str(r.mutant.path), "")
        got = [bytes(p) for _, p, _ in velodyne_packets(r.mutant.path, report)]
        assert got == [bytes(p) for p in full[:expected]], r.mutant.name
        assert not report.damaged and report.truncated == (size != 24 + sum(16 + i for i in complete))
        checked += 1
    assert checked >= 8


def test_one_bad_length_field_loses_one_record_not_the_rest(tmp_path: Path, campaign: Campaign) -> None:
    """The issue's case: the record length of record 100 of a full-length file is garbage."""
    base = campaign.bases["pcap"]
    blob = bytearray(base.read_bytes())
    records = pcap_records(bytes(blob))
    full = list(velodyne_packets(base, ImportReport(str(base), "")))
    pos, incl = records[100]
    for bad in (0x7FFFFFFF, incl + 40, 9):
        mutant = bytearray(blob)
        struct.pack_into("<I", mutant, pos + 8, bad)
        path = tmp_path / f"bad{bad}.pcap"
        path.write_bytes(bytes(mutant))
        report = ImportReport(str(path), "")
        got = list(velodyne_packets(path, report))
        assert len(full) - 2 <= len(got) <= len(full) - 1  # the damaged record (and at most its neighbour)
        assert not report.truncated and report.damaged
        start, end = report.corrupt[0]
        assert pos <= start <= pos + 16 + incl + 40 and end <= records[102][0]  # resumed by record 102
        assert "damaged: skipped" in report.problems[0]
        assert "cut" not in " ".join(report.problems)


def test_subprocess_entry_point_on_one_mutant_of_each_rule(campaign: Campaign, tmp_path: Path) -> None:
    """The console entry point itself (a fresh Python, as a user runs it) on a sample of the mutants."""
    seen: set[tuple[str, str]] = set()
    runs = 0
    for r in campaign.results:
        rule = r.mutant.name.rsplit("-", 1)[0]
        if (r.mutant.kind, rule) in seen or r.mutant.kind in ("rig", "bag") or runs >= 8:
            continue
        seen.add((r.mutant.kind, rule))
        command = "recover" if r.mutant.kind == "mcap" else "import"
        result = litmap(command, r.mutant.path, "-o", tmp_path / f"{runs}.mcap", ok=None)
        assert result.returncode in (0, 2), result.stderr
        assert result.returncode == r.outcomes[command].exit_code, (r.mutant.name, result.stderr)
        runs += 1
    assert runs == 8


@pytest.mark.parametrize("command", ["import", "review", "recover", "export"])
def test_output_that_names_the_input_is_refused(campaign: Campaign, tmp_path: Path, command: str) -> None:
    src = campaign.bases["pcap"] if command == "import" else campaign.bases["mcap-import"]
    copy = tmp_path / src.name
    shutil.copy(src, copy)
    before = copy.read_bytes()
    outcome = run(command, "self", copy, "-o", copy, *(["--force"] if command != "export" else []))
    assert outcome.verdict == CLEAN and "refusing to write over it" in outcome.stderr, outcome.stderr
    assert copy.read_bytes() == before


def test_existing_output_needs_force(campaign: Campaign, tmp_path: Path) -> None:
    good = tmp_path / "good.mcap"
    shutil.copy(campaign.bases["mcap-import"], good)
    before = good.read_bytes()
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(before[: len(before) // 2])
    refused = run("recover", "x", broken, "-o", good)
    assert refused.verdict == CLEAN and "already exists; pass --force" in refused.stderr
    assert good.read_bytes() == before
    forced = run("recover", "x", broken, "-o", good, "--force")
    assert forced.verdict == SUCCESS and "cut short" in forced.stdout
    assert good.read_bytes() != before and not (tmp_path / "good.mcap.partial").exists()
    frames = tmp_path / "frames"
    assert run("export", "x", good, "-o", frames).verdict == SUCCESS
    again = run("export", "x", good, "-o", frames)
    assert again.verdict == CLEAN and "pass --force" in again.stderr
    assert run("export", "x", good, "-o", frames, "--force").verdict == SUCCESS
    assert VELODYNE_TOPIC
