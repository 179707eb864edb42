"""In CI a missing copy of the shared data fails the run; elsewhere the data tests are skipped."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ONE_DATA_TEST = "tests/test_sim.py::test_cold_trajectory_stays_in_free_space"


def run(ci: str | None, tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    env["TOPOMEM_DATA"] = str(tmp_path / "no-data-here")
    if ci is not None:
        env["CI"] = ci
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-rs", ONE_DATA_TEST],
                          cwd=ROOT, env=env, capture_output=True, text=True)


@pytest.mark.parametrize("ci", ["true"])
def test_missing_data_fails_in_ci(tmp_path, ci):
    r = run(ci, tmp_path)
    assert r.returncode != 0, r.stdout
    assert "in CI the data tests must run" in r.stdout and "no-data-here" in r.stdout


def test_missing_data_skips_on_a_workstation(tmp_path):
    r = run(None, tmp_path)
    assert r.returncode == 0, r.stdout
    assert "1 skipped" in r.stdout and "shared data not found" in r.stdout
