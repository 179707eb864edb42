"""Behaviour tables and parameter files as hostile input: alias bombs, huge and deep files,
keys that are not names, huge values; each a short clear error (CLI: one line, exit 2)."""

import json

import pytest
from typer.testing import CliRunner

from topomem.cli import app
from topomem.nav.behaviours import BehaviourTable
from topomem.io.untrusted import MAX_DEPTH, MAX_FILE_BYTES, load_tree

runner = CliRunner()

LAUGHS = "a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n" + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join(['*' + chr(97 + i)] * 9)}]\n" for i in range(8)) + \
    "regions: {'*': careful}\n"

GOOD = """
behaviours:
  fast: &base {speed_mps: 0.5, lookahead_m: 1.0, clearance_m: 0.15, wall_following: true}
regions:
  corridor: fast
  "*": obstacle-avoidance
"""


@pytest.mark.parametrize("name, text, message", [
    ("laughs.yaml", LAUGHS, "aliases"),
    ("deep.yaml", "[" * 5000 + "]" * 5000, "nested"),
    ("deep.json", "[" * 100000 + "]" * 100000, "nested"),
    ("deepmap.yaml", "".join("  " * i + f"k{i}:\n" for i in range(MAX_DEPTH + 5)) + "  " * (MAX_DEPTH + 5) + "v: 1\n", "nested"),
    ("keys.yaml", "regions: {1: careful, '*': careful}\n", "keys must be text"),
    ("keys2.yaml", "regions: {[a, b]: careful, '*': careful}\n", "not valid YAML|keys must be text"),
    ("date.yaml", "regions: {'*': careful}\nbehaviours: {x: 2024-01-01}\n", "type date"),
    ("big.yaml", "#" * (MAX_FILE_BYTES + 10), "larger than"),
    ("bin.yaml", "\xff\xfe", "not valid YAML"),
])
def test_hostile_behaviour_tables_are_refused_briefly(tmp_path, name, text, message):
    f = tmp_path / name
    f.write_bytes(text.encode("latin-1") if name == "bin.yaml" else text.encode())
    with pytest.raises(ValueError, match=message) as e:
        BehaviourTable.load(f)
    assert len(str(e.value)) < 600


def test_untrusted_values_are_not_echoed(tmp_path):
    f = tmp_path / "t.json"
    huge = "x" * 500_000
    f.write_text(json.dumps({"behaviours": {"b": {"speed_mps": huge, "lookahead_m": 1.0, "clearance_m": 0.1,
                                                  "wall_following": True}}, "regions": {"*": "b"}}))
    with pytest.raises(ValueError, match="speed_mps") as e:
        BehaviourTable.load(f)
    assert len(str(e.value)) < 400
    f.write_text(json.dumps({"behaviours": {}, "regions": {"*": "careful", "y" * 100_000: 7}}))
    with pytest.raises(ValueError, match="must name a behaviour") as e:
        BehaviourTable.load(f)
    assert len(str(e.value)) < 400


def test_anchors_without_aliases_and_ordinary_tables_still_load(tmp_path):
    f = tmp_path / "good.yaml"
    f.write_text(GOOD)
    t = BehaviourTable.load(f)
    assert t("corridor").speed_mps == 0.5 and t("kitchen").name == "obstacle-avoidance"
    assert load_tree(f, "table")["regions"]["corridor"] == "fast"


@pytest.mark.parametrize("name, text, message", [
    ("laughs.yaml", LAUGHS.replace("regions: {'*': careful}\n", ""), "aliases"),
    ("deep.yaml", "episodic: " + "[" * 3000 + "]" * 3000 + "\n", "nested"),
    ("deep.json", '{"episodic": ' + "[" * 100000 + "]" * 100000 + "}", "nested"),
    ("keys.yaml", "batch_size: 10\n7: 3\n", "keys must be text"),
    ("keys.json", '{"episodic": {"alpha1": 0.5}, "localizer": [1, 2]}', "localizer parameters must be a mapping"),
    ("big.json", " " * (MAX_FILE_BYTES + 1), "larger than"),
    ("particles.yaml", "localizer: {n_particles: 1000000000}\n", "n_particles must be at most"),
    ("search.yaml", "localizer: {search_m: 1.0e+300}\n", "search_m"),
    ("huge.yaml", "episodic: {alpha1: '" + "z" * 200_000 + "'}\n", "alpha1"),
])
def test_hostile_configs_give_one_line_and_exit_2(tmp_path, name, text, message):
    f = tmp_path / name
    f.write_text(text)
    r = runner.invoke(app, ["map", "sim:office", "--config", str(f), "--out", str(tmp_path / "out")])
    assert r.exit_code == 2, r.output
    assert r.output.startswith("error:") and len(r.output.strip().splitlines()) == 1 and len(r.output) < 700, r.output
    import re

    assert re.search(message, r.output), r.output
    assert not (tmp_path / "out").exists()


def test_a_hostile_behaviours_file_on_the_command_line(tmp_path):
    f = tmp_path / "laughs.yaml"
    f.write_text(LAUGHS)
    r = runner.invoke(app, ["navigate-bench", "sim:office", "--tasks", "1", "--behaviours", str(f)])
    assert r.exit_code == 2 and r.output.startswith("error:") and "aliases" in r.output, r.output
    assert len(r.output) < 600
