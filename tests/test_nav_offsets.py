"""Plans say how far a start or goal position lies from the map, and refuse one off it."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from topomem.cli import app
from topomem.nav import parse_goal, plan
from topomem.nav.planner import DEFAULT_MAX_OFFSET_M

from test_nav import loop_map  # noqa: F401 - the fixture

runner = CliRunner()


def test_offsets_are_reported_and_a_position_off_the_map_is_refused(loop_map):  # noqa: F811
    mem = loop_map
    p = plan(mem, (2.0, 3.1), start=(0.05, 0.0))
    assert p.ok
    assert p.start_offset_m == pytest.approx(np.linalg.norm(mem.place_position(p.start) - [0.05, 0.0]))
    assert p.goal_offset_m == pytest.approx(np.linalg.norm(mem.place_position(p.goal_place) - [2.0, 3.1]))
    assert plan(mem, "office", start=mem.nearest_place(0, 0)).start_offset_m is None  # a place: no offset
    far = plan(mem, "office", start=(1000.0, 1000.0))
    assert not far.ok and far.path == [] and "start lies" in far.reason and far.start_offset_m > 1000
    off = plan(mem, (2.0, 3.0 + DEFAULT_MAX_OFFSET_M + 0.5), start=(0.0, 0.0))
    assert not off.ok and "goal lies" in off.reason and off.goal_offset_m > DEFAULT_MAX_OFFSET_M
    assert plan(mem, (2.0, 3.0 + DEFAULT_MAX_OFFSET_M + 0.5), start=(0.0, 0.0), max_offset_m=float("inf")).ok
    with pytest.raises(ValueError, match="max_offset_m"):
        plan(mem, "office", start=(0.0, 0.0), max_offset_m=float("nan"))


@pytest.mark.parametrize("text", ["nan,1", "1,nan", "inf,0", "-inf,2", "NaN, 1", "1e999,0"])
def test_non_finite_positions_are_malformed_not_labels(text):
    with pytest.raises(ValueError, match="finite"):
        parse_goal(text)


def test_navigate_cli_refuses_far_starts_and_malformed_positions(loop_map, tmp_path):  # noqa: F811
    loop_map.save(tmp_path / "map.db")
    db = str(tmp_path / "map.db")
    r = runner.invoke(app, ["navigate", db, "--to", "office", "--from", "1000,1000", "--json"])
    assert r.exit_code == 1, r.output
    d = json.loads(r.stdout)
    assert d["ok"] is False and "start lies" in d["reason"] and d["start_offset_m"] > 1000
    r = runner.invoke(app, ["navigate", db, "--to", "office", "--from", "1000,1000", "--max-offset", "inf", "--json"])
    assert r.exit_code == 0 and json.loads(r.stdout)["ok"]
    r = runner.invoke(app, ["navigate", db, "--to", "office", "--from", "0.1,0"])
    assert r.exit_code == 0 and "start position lies" in r.stdout
    for args, msg in ((["--to", "nan,1"], "bad --to"), (["--to", "office", "--from", "inf,0"], "bad --from"),
                      (["--to", "office", "--max-offset", "-1"], "--max-offset")):
        r = runner.invoke(app, ["navigate", db, *args])
        assert r.exit_code == 2 and msg in r.output and r.output.startswith("error:"), (args, r.output)
