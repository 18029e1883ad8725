"""The reliability campaign, run once per session and shared by the tests that check its outcomes."""

from __future__ import annotations

from pathlib import Path

import pytest
from campaign import Campaign, make_bases, make_mutants, run_campaign
from runner import free_udp_ports


@pytest.fixture(scope="session")
def campaign(shared_data: Path, vlp16, tmp_path_factory: pytest.TempPathFactory) -> Campaign:
    work = tmp_path_factory.mktemp("reliability")
    bases = make_bases(shared_data, vlp16.mcap, work / "bases")
    mutants = make_mutants(bases, work / "mutants", 1, tuple(free_udp_ports(2)))
    return run_campaign(bases, mutants, work / "outputs")
