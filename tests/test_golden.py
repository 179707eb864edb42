"""Golden figures: what docs/results.md publishes is what the code measures, within stated margins.

Across commits and machines a change is judged by these figures, not by a hash of the map: the
paper protocol on the five shared COLD runs (EPMN and SMN accuracy within 0.5 points, place counts
within 3 %, region counts within 3 % or 2 regions), and localization from drifting odometry on two
of them (share within 0.25 m within 0.5 points, median error within 10 % or 2 mm). Regenerating
docs/results.md (`python benchmarks/results.py`, `python benchmarks/localization.py`) after a
change that moves a figure is what updates the golden values.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from conftest import DATA
from topomem.cli import app

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results.md"
PAPER_RUNS = ["freiburg/seq1_cloudy1", "freiburg/seq2_cloudy1", "freiburg/seq3_cloudy1",
              "saarbruecken/seq1_cloudy1", "saarbruecken/seq2_cloudy1"]
LOCALIZATION_RUNS = ["saarbruecken/seq1_cloudy1", "freiburg/seq1_cloudy1"]

ACCURACY_POINTS = 0.5  # percentage points
COUNT_SHARE = 0.03
REGION_SLACK = 2
MEDIAN_SHARE, MEDIAN_FLOOR_M = 0.10, 0.002


def table(heading: str) -> list[dict[str, str]]:
    """The first markdown table after the line starting with `heading`, as rows keyed by header."""
    lines = RESULTS.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(heading))
    first = next(i for i, line in enumerate(lines) if i > start and line.startswith("|"))
    rows = []
    for line in lines[first:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip().strip("|").split("|")])
    header, body = rows[0], rows[2:]
    return [dict(zip(header, r)) for r in body]


def number(cell: str) -> float:
    return float(re.match(r"[-+0-9.]+", cell).group())


def run_cli(*args: str) -> None:
    r = CliRunner().invoke(app, list(args))
    assert r.exit_code == 0, r.output


def test_tables_parse():
    """The published tables are there and hold a row for every run the golden tests check."""
    paper = {r["run"]: r for r in table("## Paper protocol")}
    loc = {r["run"]: r for r in table("## Localization under odometry drift")}
    assert set(PAPER_RUNS) <= set(paper) and set(LOCALIZATION_RUNS) <= set(loc)
    assert 0 < number(paper["freiburg/seq1_cloudy1"]["acc EPMN 0.1 m %"]) <= 100


def close_count(got: int, want: float, share: float, slack: int = 0) -> bool:
    return abs(got - want) <= max(share * want, slack)


@pytest.mark.needs_data
@pytest.mark.parametrize("run", PAPER_RUNS)
def test_paper_protocol_matches_results_md(run, tmp_path):
    want = {r["run"]: r for r in table("## Paper protocol")}[run]
    run_cli("map", str(DATA / "cold" / run), "--out", str(tmp_path / "m"))
    m = json.loads((tmp_path / "m" / "metrics.json").read_text())
    e, s = m["epmn"], m["smn"]
    got = {"acc EPMN 0.1 m %": 100 * e["accuracy_0.1m"], "acc SMN %": 100 * s["label_accuracy"]}
    for key, value in got.items():
        assert abs(value - number(want[key])) <= ACCURACY_POINTS, (run, key, value, want[key])
    assert m["frames"] == int(want["frames"])
    assert close_count(e["nodes"], number(want["EPMN nodes"]), COUNT_SHARE), (run, e["nodes"], want["EPMN nodes"])
    assert close_count(s["nodes"], number(want["SMN nodes"]), COUNT_SHARE, REGION_SLACK), (run, s["nodes"])


@pytest.mark.needs_data
@pytest.mark.parametrize("run", LOCALIZATION_RUNS)
def test_localization_matches_results_md(run, tmp_path):
    """The map from the recorded pose, then the same run (sensor seed 1) from odometry noise 1."""
    want = {r["run"]: r for r in table("## Localization under odometry drift")}[run]
    run_cli("map", str(DATA / "cold" / run), "--out", str(tmp_path / "m"))
    run_cli("eval", str(DATA / "cold" / run), "--map", str(tmp_path / "m" / "map.db"), "--out", str(tmp_path / "e"),
            "--odometry-noise", "1", "--seed", "1")
    loc = json.loads((tmp_path / "e" / "metrics.json").read_text())["localization"]
    share = 100 * loc["accuracy_0.25m"]
    assert abs(share - number(want["noise 1: within 0.25 m %"])) <= ACCURACY_POINTS, (run, share)
    median, published = loc["median_error_m"], number(want["median m"])
    assert abs(median - published) <= max(MEDIAN_SHARE * published, MEDIAN_FLOOR_M), (run, median, published)
