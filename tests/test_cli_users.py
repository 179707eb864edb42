"""The CLI as users expect it: --version, -v / -q through logging, SOURCE-style metavariables and
flags without a value placeholder in help, info short with --params for the parameters."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from topomem import __version__
from topomem.cli import app
from topomem.memory import Memory

runner = CliRunner()


def test_version():
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and r.output.strip() == f"topomem {__version__}"


def test_help_metavariables():
    r = runner.invoke(app, ["map", "--help"], env={"COLUMNS": "200"}, prog_name="topomem")
    assert r.exit_code == 0
    assert "Usage: topomem map [OPTIONS] SOURCE" in r.output
    assert "<bool>" not in r.output and "<str>" not in r.output and "{source}" not in r.output
    assert "--truth TOPIC|FILE.tum" in r.output and "--odometry recorded|wheel" in r.output
    line = next(x for x in r.output.splitlines() if "--force" in x)
    assert line.split()[:2] == ["--force", "replace"]  # a flag takes no value
    r = runner.invoke(app, ["export", "--help"], env={"COLUMNS": "200"}, prog_name="topomem")
    assert "Usage: topomem export [OPTIONS] MAP" in r.output and "--format tum|kitti|graphml|map_server" in r.output


def test_info_short_and_params(tmp_path):
    mem = Memory()
    for i in range(20):
        mem.observe(np.array([1.0, i % 3, 0.5]), (0.1 * i, 0.0), label="hall" if i < 10 else "lab")
    mem.save(tmp_path / "m.db")
    r = runner.invoke(app, ["info", str(tmp_path / "m.db")])
    assert r.exit_code == 0 and "20 frames" in r.output and "labels: hall, lab" in r.output
    assert len(r.output.strip().splitlines()) <= 4 and "laser_fov_deg" not in r.output
    r = runner.invoke(app, ["info", str(tmp_path / "m.db"), "--params"])
    assert r.exit_code == 0
    body = r.output[r.output.index("{"):]
    assert json.loads(body)["localizer"]["laser_fov_deg"] == 180.0


def test_verbose_and_quiet_through_logging(tmp_path):
    from test_rosbag_shapes import robot  # a small bag
    from topomem.io.datasets.writebag import write_messages

    write_messages(tmp_path / "b", robot("sqlite3", n=45), "sqlite3")
    r = runner.invoke(app, ["-v", "map", str(tmp_path / "b"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    assert "b: 45 frames from /camera/image_raw/compressed; odometry /tf odom -> base_footprint" in r.output
    r = runner.invoke(app, ["map", str(tmp_path / "b"), "--out", str(tmp_path / "o2")])
    assert r.exit_code == 0 and "45 frames from" not in r.output
    r = runner.invoke(app, ["-q", "map", str(tmp_path / "b"), "--out", str(tmp_path / "o3")])
    assert r.exit_code == 0 and "45 frames from" not in r.output


def test_carmen_wheel_odometry(tmp_path):
    """--odometry wheel on a CARMEN log feeds its ODOM lines and scores against the corrected poses."""
    from test_cli import write_carmen

    write_carmen(tmp_path / "run.log", n=60)
    r = runner.invoke(app, ["map", str(tmp_path / "run.log"), "--out", str(tmp_path / "w"), "--odometry", "wheel"])
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "w" / "metrics.json").read_text())
    assert m["odometry"] == "wheel" and m["ground_truth"].startswith("the log's corrected poses")
    assert m["scored_against"] == "ground truth node positions"
    loc = m["localization"]
    # ODOM lags the corrected pose by 0.01 m in x and 0.02 m in y: the raw odometry is that far off
    assert loc["odometry_median_error_m"] == pytest.approx(np.hypot(0.01, 0.02) + 0.0, abs=0.03)
    assert (tmp_path / "w" / "truth.tum").is_file() and (tmp_path / "w" / "trajectory.tum").is_file()
    r = runner.invoke(app, ["map", str(tmp_path / "run.log"), "--out", str(tmp_path / "r")])
    assert json.loads((tmp_path / "r" / "metrics.json").read_text())["odometry"] == "recorded"
