"""Shared fixtures: locating the public test data in ``<root>/shared/data`` next to the repository."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data``; missing data fails under CI=true and skips (with the reason) elsewhere."""
    if not SHARED_DATA.is_dir():
        reason = f"shared test data not found at {SHARED_DATA.resolve()}"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(reason)
        pytest.skip(reason)
    return SHARED_DATA.resolve()
