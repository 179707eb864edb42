"""Shared test settings: where the shared data lives, and what a missing copy means.

Tests marked `needs_data` use ../shared/data (or $TOPOMEM_DATA). Without it they are skipped on a
developer's machine, but in CI (CI=true) a missing copy is a failure: a run that skipped the data
tests is not green.
"""

import os
from pathlib import Path

import pytest

DATA = Path(os.environ.get("TOPOMEM_DATA") or Path(__file__).resolve().parents[2] / "shared" / "data")


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def pytest_configure(config):
    config.addinivalue_line("markers", "needs_data: uses the shared COLD and CARMEN data (../shared/data)")


def pytest_runtest_setup(item):
    if item.get_closest_marker("needs_data") is None or (DATA / "cold").is_dir():
        return
    msg = f"shared data not found at {DATA}"
    if in_ci():
        pytest.fail(f"{msg}: in CI the data tests must run (set TOPOMEM_DATA or provide ../shared/data)",
                    pytrace=False)
    pytest.skip(msg)
