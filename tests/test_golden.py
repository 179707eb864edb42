"""Golden figures: what docs/results.md publishes is what the code measures, within stated margins.

Across commits and machines a change is judged by these figures, not by a hash of the map: the
paper protocol on the five shared COLD runs, and localization from drifting odometry on two of
them. Margins:
- places (EPMN): accuracy within 0.5 points, count within 3 %;
- regions (SMN): label accuracy within 3 points, count within 25 % or 3 regions. The regions
  depend on which places the replay draws at random: drawing the same number of starts another
  way (and nothing else) moved Saarbruecken seq2's regions from 55 to 66 and Saarbruecken seq1's
  label accuracy by 0.3-2.8 points over three memory seeds, so a tighter margin would flag any
  change that uses the generator differently;
- localization: the share within 0.25 m within 0.5 points, the median error within 10 % or 2 mm.
Regenerating docs/results.md (`python benchmarks/results.py`, `python benchmarks/localization.py`)
after a change that moves a figure is what updates the golden values. The module maps every
shared COLD run once (`cold_maps`) and checks the maps' sanity and a cross-run eval on them too.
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
LOCALIZATION_RUNS = ["saarbruecken/seq1_cloudy1"]  # and freiburg/seq1_cloudy1 in the CLI eval test

ACCURACY_POINTS = 0.5  # percentage points
COUNT_SHARE = 0.03
REGION_POINTS, REGION_SHARE, REGION_SLACK = 3.0, 0.25, 3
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


@pytest.fixture(scope="module")
def cold_maps(tmp_path_factory):
    """`topomem map` of every shared COLD run (the paper protocol, defaults), once for the module."""
    out = {}
    for run in PAPER_RUNS:
        d = tmp_path_factory.mktemp(run.replace("/", "_"))
        run_cli("map", str(DATA / "cold" / run), "--out", str(d))
        out[run] = d
    return out


@pytest.mark.needs_data
@pytest.mark.parametrize("run", PAPER_RUNS)
def test_paper_protocol_matches_results_md(cold_maps, run):
    want = {r["run"]: r for r in table("## Paper protocol")}[run]
    m = json.loads((cold_maps[run] / "metrics.json").read_text())
    e, s = m["epmn"], m["smn"]
    assert m["frames"] == int(want["frames"])
    epmn, smn = 100 * e["accuracy_0.1m"], 100 * s["label_accuracy"]
    assert abs(epmn - number(want["acc EPMN 0.1 m %"])) <= ACCURACY_POINTS, (run, epmn, want["acc EPMN 0.1 m %"])
    assert close_count(e["nodes"], number(want["EPMN nodes"]), COUNT_SHARE), (run, e["nodes"], want["EPMN nodes"])
    assert abs(smn - number(want["acc SMN %"])) <= REGION_POINTS, (run, smn, want["acc SMN %"])
    assert close_count(s["nodes"], number(want["SMN nodes"]), REGION_SHARE, REGION_SLACK), (run, s["nodes"])


@pytest.mark.needs_data
@pytest.mark.parametrize("run", PAPER_RUNS)
def test_cold_maps_with_sane_metrics(cold_maps, run):
    d = cold_maps[run]
    m = json.loads((d / "metrics.json").read_text())
    assert m["epmn"]["accuracy_0.1m"] > 0.9 and m["epmn"]["accuracy_0.25m"] > 0.99
    assert m["smn"]["label_accuracy"] > 0.9
    assert m["epmn"]["nodes"] < m["frames"] / 2 and m["smn"]["nodes"] < m["epmn"]["nodes"] / 4
    assert (d / "figures" / "camera_strip.png").is_file()


@pytest.mark.needs_data
def test_eval_a_freiburg_run_against_another(cold_maps, tmp_path):
    run_cli("eval", str(DATA / "cold" / "freiburg" / "seq2_cloudy1"),
            "--map", str(cold_maps["freiburg/seq1_cloudy1"] / "map.db"), "--out", str(tmp_path))
    m = json.loads((tmp_path / "metrics.json").read_text())
    # seq2 also drives where seq1 never went; where it overlaps, the map localizes it
    assert 0.5 < m["epmn"]["on_map_share"] < 1.0
    assert m["epmn"]["accuracy_0.1m_on_map"] > 0.3 and m["epmn"]["accuracy_0.25m"] > 0.5
    assert m["smn"]["label_accuracy"] > 0.5


@pytest.mark.needs_data
@pytest.mark.parametrize("run", LOCALIZATION_RUNS)
def test_localization_matches_results_md(cold_maps, run, tmp_path):
    """The map from the recorded pose, then the same run (sensor seed 1) from odometry noise 1."""
    run_cli("eval", str(DATA / "cold" / run), "--map", str(cold_maps[run] / "map.db"), "--out", str(tmp_path / "e"),
            "--odometry-noise", "1", "--seed", "1")
    loc = json.loads((tmp_path / "e" / "metrics.json").read_text())["localization"]
    assert_localization_row(run, loc)


def assert_localization_row(run: str, loc: dict) -> None:
    want = {r["run"]: r for r in table("## Localization under odometry drift")}[run]
    share = 100 * loc["accuracy_0.25m"]
    assert abs(share - number(want["noise 1: within 0.25 m %"])) <= ACCURACY_POINTS, (run, share)
    median, published = loc["median_error_m"], number(want["median m"])
    assert abs(median - published) <= max(MEDIAN_SHARE * published, MEDIAN_FLOOR_M), (run, median, published)


@pytest.mark.needs_data
def test_eval_drifting_and_kidnapped_against_the_map(cold_maps, tmp_path):
    """The localizer through the CLI: the run against its own map from drifting odometry (known
    start) and from an unknown start; the new frames.csv columns and metrics keys are there."""
    seq = DATA / "cold" / "freiburg" / "seq1_cloudy1"
    mp = cold_maps["freiburg/seq1_cloudy1"] / "map.db"
    for start in ("known", "unknown"):
        out = tmp_path / start
        r = CliRunner().invoke(app, ["eval", str(seq), "--map", str(mp), "--out", str(out), "--odometry-noise", "1",
                                "--start", start])
        assert r.exit_code == 0, r.output
        m = json.loads((out / "metrics.json").read_text())
        loc = m["localization"]
        assert set(loc) >= {"accuracy_0.25m", "accuracy_0.5m", "median_error_m", "odometry_median_error_m",
                            "relocalized_after_frames", "accuracy_0.5m_on_map"}
        # far better than the raw odometry, which drifts metres off
        assert loc["odometry_median_error_m"] > 1.0
        assert loc["median_error_m"] < 0.15 and loc["accuracy_0.25m"] > 0.85, loc
        assert loc["relocalized_after_frames"] is not None and loc["relocalized_after_frames"] <= 30
        with open(out / "frames.csv") as fh:
            head = fh.readline().strip().split(",")
        assert {"est_x", "est_y", "est_heading", "localized"} <= set(head)
        assert (out / "figures" / "localization.png").is_file()
        if start == "known":  # the localization table's row for this run (sensor seed 1, noise 1)
            assert_localization_row("freiburg/seq1_cloudy1", loc)
    r = CliRunner().invoke(app, ["eval", str(seq), "--map", str(mp), "--out", str(tmp_path / "bad"), "--start", "maybe"])
    assert r.exit_code == 2 and "--start" in r.output
