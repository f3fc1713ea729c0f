"""Shared fixtures and skip rules.

Tests that need ../shared/data skip with a message where it is absent. Tests
that need a server or a browser skip where it is missing, except under
TCSR_REQUIRE_ALL=1 (set by .ci/run), where a missing piece fails the test.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("TCSR_SHARED_DATA", ROOT.parent / "shared" / "data"))
REQUIRE_ALL = os.environ.get("TCSR_REQUIRE_ALL") == "1"


def require(condition: bool, reason: str) -> None:
    """Skip (or, under TCSR_REQUIRE_ALL=1, fail) the calling test unless condition holds."""
    if condition:
        return
    if REQUIRE_ALL:
        pytest.fail(f"required in CI but missing: {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The folder of real mesh sequences with ground truth; skips where absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared mesh sequences not found at {SHARED_DATA}")
    return SHARED_DATA
