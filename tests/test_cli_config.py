"""`--config FILE` on every command that takes parameters: the command's options (and, where it
learns a memory, the memory's parameters) from JSON or YAML, the command line winning; unknown
keys and bad values are one line `error: ...` naming the key, exit 2, nothing written."""

import json

import pytest
from typer.testing import CliRunner

from test_cli_errors import write_carmen
from topomem.cli import app

runner = CliRunner()


def one_line_error(r, *needles):
    assert r.exit_code == 2, r.output
    assert r.output.startswith("error:") and len(r.output.strip().splitlines()) == 1, r.output
    for n in needles:
        assert n in r.output, r.output


@pytest.fixture
def log(tmp_path):
    return write_carmen(tmp_path / "run.log", n=30)


def test_map_takes_options_and_parameters_from_one_file(log, tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("seed: 3\nodometry-noise: 0.5\ncondition: night\nparams: {batch_size: 4}\n")
    r = runner.invoke(app, ["map", str(log), "--out", str(tmp_path / "o"), "--config", str(cfg)])
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert (m["seed"], m["odometry_noise"], m["condition"]) == (3, 0.5, "night")
    assert m["params"]["batch_size"] == 4
    # the command line wins over the file
    r = runner.invoke(app, ["map", str(log), "--out", str(tmp_path / "o2"), "--config", str(cfg), "--seed", "5"])
    assert r.exit_code == 0, r.output
    m2 = json.loads((tmp_path / "o2" / "metrics.json").read_text())
    assert m2["seed"] == 5 and m2["odometry_noise"] == 0.5
    # a run's metrics.json given back: its parameters only (its other keys are a record, not options)
    r = runner.invoke(app, ["map", str(log), "--out", str(tmp_path / "o3"), "--config", str(tmp_path / "o" / "metrics.json")])
    assert r.exit_code == 0, r.output
    m3 = json.loads((tmp_path / "o3" / "metrics.json").read_text())
    assert m3["params"] == m["params"] and m3["seed"] == 0


def test_eval_takes_options_but_not_memory_parameters(log, tmp_path):
    assert runner.invoke(app, ["map", str(log), "--out", str(tmp_path / "m")]).exit_code == 0
    cfg = tmp_path / "e.json"
    cfg.write_text(json.dumps({"start": "unknown", "seed": 7}))
    r = runner.invoke(app, ["eval", str(log), "--map", str(tmp_path / "m" / "map.db"), "--out", str(tmp_path / "e"),
                            "--config", str(cfg)])
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert m["seed"] == 7 and m["localization"]["start"] == "unknown"
    cfg.write_text(json.dumps({"episodic": {"alpha1": 0.5}}))
    r = runner.invoke(app, ["eval", str(log), "--map", str(tmp_path / "m" / "map.db"), "--out", str(tmp_path / "e2"),
                            "--config", str(cfg)])
    one_line_error(r, "'episodic' is a memory parameter", "of the map")
    assert not (tmp_path / "e2").exists()


@pytest.mark.parametrize("command", [
    ["map", "sim:office", "--out", "OUT"],
    ["demo", "--out", "OUT"],
    ["eval", "sim:office", "--map", "OUT/none.db", "--out", "OUT"],
    ["navigate-bench", "sim:office", "--tasks", "1", "--out", "OUT"],
    ["lifelong", "sim:office", "--laps", "1", "--out", "OUT"],
    ["bench", "sim:office:seed=1", "--out", "OUT"],
    ["navigate", "OUT/none.db", "--to", "kitchen", "--out", "OUT"],
])
@pytest.mark.parametrize("text, needles", [
    ('{"sead": 3}', ["unknown key 'sead'", "the options of"]),
    ('{"seed": "3"}', ["seed (--seed) must be an integer, got '3'"]),
    ('{"seed": true}', ["seed (--seed) must be an integer, got true"]),
    ('{"odometry_noise": [1]}', ["odometry_noise (--odometry-noise) must be a number, got a list of 1"]),
    ('{"camera": 3}', ["camera (--camera) must be text, got 3"]),
    ('[1, 2]', ["expected a mapping"]),
    ('{"' + "k" * 5000 + '": 1}', ["unknown key 'kkkk", "(5000 characters)"]),
])
def test_bad_keys_and_values_in_every_command(tmp_path, command, text, needles):
    if command[0] == "bench" and "seed" in text:
        text = text.replace("seed", "starts").replace("(--starts", "(--starts")
        needles = [n.replace("seed", "starts") for n in needles]
    if command[0] in ("demo", "navigate") and "odometry_noise" in text:
        pytest.skip(f"{command[0]} has no --odometry-noise")
    if command[0] == "navigate" and ("seed" in text or "camera" in text):
        text, needles = text.replace("seed", "max-offset").replace("camera", "by"), [
            n.replace("seed (--seed)", "max-offset (--max-offset)").replace("an integer", "a number").replace(
                "camera (--camera)", "by (--by)") for n in needles]
    cfg = tmp_path / "c.json"
    cfg.write_text(text)
    out = tmp_path / "o"
    args = [a.replace("OUT", str(out)) for a in command] + ["--config", str(cfg)]
    r = runner.invoke(app, args)
    one_line_error(r, *needles)
    assert len(r.output) < 700 and not out.exists()


def test_values_out_of_range_are_the_options_own_errors(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("radius: 5.0\n")
    r = runner.invoke(app, ["navigate-bench", "sim:office", "--tasks", "1", "--config", str(cfg)])
    one_line_error(r, "--radius must be a number of metres in (0, 1]")
    cfg.write_text("jobs: 0\n")
    one_line_error(runner.invoke(app, ["bench", "sim:office:seed=1", "--config", str(cfg)]), "--jobs must be 1..256")
    cfg.write_text("conditions: foggy\n")
    one_line_error(runner.invoke(app, ["lifelong", "sim:office", "--laps", "1", "--out", str(tmp_path / "l"),
                                       "--config", str(cfg)]), "unknown condition 'foggy'")
    cfg.write_text("json: true\nparams: {replay: paper}\nbatch_size: 2\n")
    one_line_error(runner.invoke(app, ["navigate-bench", "sim:office", "--tasks", "1", "--config", str(cfg)]),
                   "is a memory parameter")
    cfg.write_text("params: {batch_size: 2}\nbatch_size: 3\n")
    one_line_error(runner.invoke(app, ["map", "sim:office", "--out", str(tmp_path / "m"), "--config", str(cfg)]),
                   "batch_size given both")
    assert not (tmp_path / "m").exists() and not (tmp_path / "l").exists()


def test_lifelong_takes_its_options_and_memory_parameters(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("features: cheap\nconditions: sunny\nparams: {batch_size: 4}\n")
    r = runner.invoke(app, ["lifelong", "sim:office", "--laps", "1", "--out", str(tmp_path / "l"), "--json",
                            "--config", str(cfg)])
    assert r.exit_code == 0, r.output
    from topomem import Memory

    assert Memory.load(tmp_path / "l" / "map.db").params.batch_size == 4
    assert json.loads(r.stdout)["laps"][0]["condition"] == "sunny"
    # resuming with another setting in the file is refused as on the command line
    cfg.write_text("features: camera\n")
    r = runner.invoke(app, ["lifelong", "sim:office", "--laps", "2", "--out", str(tmp_path / "l"), "--resume",
                            "--config", str(cfg)])
    one_line_error(r, "--features differs from the saved run's")


def test_navigate_takes_its_options_from_the_file(log, tmp_path):
    assert runner.invoke(app, ["map", str(log), "--out", str(tmp_path / "m")]).exit_code == 0
    cfg = tmp_path / "n.yaml"
    cfg.write_text("from: node:0\njson: true\nundriven-penalty: .inf\n")
    r = runner.invoke(app, ["navigate", str(tmp_path / "m" / "map.db"), "--to", "node:3", "--config", str(cfg)])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["start"] == 0 and d["path"][-1] == 3
