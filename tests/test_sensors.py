"""`--sensors camera`: no scan reaches the memory, in mapping, localizing and driving."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from topomem import Memory
from topomem.cli import app
from topomem.io.datasets import open_source
from topomem.io.sensing import SensorUse, with_sensors

runner = CliRunner()

TINY = "sim:office:laps=1:seed=3:speed=2"  # the office at its fastest: a few hundred frames


@pytest.fixture
def scans_seen(monkeypatch):
    """Every laser argument the memory is handed (observe and localize), and every call of the
    laser features: a scan that leaks into the memory shows up here."""
    seen = {"observe": [], "localize": [], "laser_features": 0}
    observe, localize = Memory.observe, Memory.localize

    def obs(self, *a, laser=None, **k):
        seen["observe"].append(laser is not None)
        return observe(self, *a, laser=laser, **k)

    def loc(self, *a, laser=None, **k):
        seen["localize"].append(laser is not None)
        return localize(self, *a, laser=laser, **k)

    import topomem.eval.metrics as metrics

    real = metrics.laser_features

    def feats(*a, **k):
        seen["laser_features"] += 1
        return real(*a, **k)

    monkeypatch.setattr(Memory, "observe", obs)
    monkeypatch.setattr(Memory, "localize", loc)
    monkeypatch.setattr(metrics, "laser_features", feats)
    return seen


def test_camera_only_map_and_eval_pass_no_scan(tmp_path, scans_seen):
    r = runner.invoke(app, ["map", TINY, "--out", str(tmp_path / "m"), "--sensors", "camera"])
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "m" / "metrics.json").read_text())
    assert m["sensors"] == "camera"
    assert scans_seen["observe"] and not any(scans_seen["observe"])
    assert not any(scans_seen["localize"])
    mem = Memory.load(tmp_path / "m" / "map.db")
    assert not mem.field_.ready  # no laser hit was kept
    assert mem.episodic.n_features == 256  # the CNN's block alone: no laser features joined it
    r = runner.invoke(app, ["eval", TINY, "--map", str(tmp_path / "m" / "map.db"), "--out", str(tmp_path / "e"),
                            "--sensors", "camera", "--odometry-noise", "1", "--start", "unknown"])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "e" / "metrics.json").read_text())["sensors"] == "camera"
    assert scans_seen["localize"] and not any(scans_seen["localize"])
    assert scans_seen["laser_features"] == 0


def test_the_recorder_sees_scans_when_the_laser_is_on(tmp_path, scans_seen):
    """The planted leak: the same run with the laser on hands the memory scans, and the checks
    of the camera-only test would fail."""
    r = runner.invoke(app, ["map", TINY, "--out", str(tmp_path / "m"), "--sensors", "camera+laser",
                            "--odometry-noise", "1"])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "m" / "metrics.json").read_text())["sensors"] == "camera+laser"
    assert all(scans_seen["observe"]) and all(scans_seen["localize"])
    assert Memory.load(tmp_path / "m" / "map.db").field_.ready


def test_default_is_what_the_source_has_and_bad_choices_are_refused(tmp_path):
    src, use = with_sensors(open_source(TINY), None)
    fr = next(iter(src.frames()))
    assert fr.laser is not None and fr.image is not None and use.name == "camera+laser"
    src, use = with_sensors(open_source(TINY), "camera")
    fr = next(iter(src.frames()))
    assert fr.laser is None and fr.image is not None and use.name == "camera"
    with pytest.raises(ValueError, match="sensors"):
        SensorUse("laser")
    r = runner.invoke(app, ["map", TINY, "--out", str(tmp_path / "x"), "--sensors", "sonar"])
    assert r.exit_code == 2 and "--sensors" in r.output
    r = runner.invoke(app, ["map", TINY, "--out", str(tmp_path / "x"), "--sensors", "camera", "--features", "both"])
    assert r.exit_code == 2 and "--features both reads the laser" in " ".join(r.output.split())
    assert not (tmp_path / "x").exists()


def test_camera_only_driving_hands_the_memory_no_scan(scans_seen):
    from topomem.nav.bench import learn_world, make_tasks, run_task

    w = learn_world(TINY, sensors="camera")
    assert w.sensors == "camera" and not w.memory.field_.ready
    task = make_tasks(w, 1, seed=0, radius_m=0.1)[0]
    before = len(scans_seen["localize"])
    out = run_task(w, task, odometry_noise=1.0, seed=1, max_steps=40)
    assert out.steps > 0
    assert len(scans_seen["localize"]) > before and not any(scans_seen["localize"][before:])
    # the same task with the laser on does hand it scans
    w.sensors = "camera+laser"
    before = len(scans_seen["localize"])
    run_task(w, task, odometry_noise=1.0, seed=1, max_steps=5)
    assert all(scans_seen["localize"][before:])


def test_camera_only_lifelong_passes_no_scan(tmp_path, scans_seen):
    from topomem.eval.lifelong import Lifelong

    run = Lifelong("sim:office", 1, ("cloudy",), odometry_noise=1.0, seed=0, features="cheap", sensors="camera")
    run.run(tmp_path)
    assert scans_seen["observe"] and not any(scans_seen["observe"])
    assert json.loads((tmp_path / "lifelong.json").read_text())["params"]["sensors"] == "camera"
    assert Lifelong.load(tmp_path).sensors == "camera"
