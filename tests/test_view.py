"""--rrd writes a recording for the rerun viewer; read back headless, it holds the map's places,
edges, regions and laser hits, and per frame the estimate, the truth and the particles."""

import json

import pytest
from typer.testing import CliRunner

pytest.importorskip("rerun")
pytest.importorskip("rosbags")

from topomem.cli import app  # noqa: E402
from topomem.memory import Memory  # noqa: E402
from topomem.eval.view import read_recording  # noqa: E402



def test_rrd_of_a_bag_run(tmp_path):
    from test_rosbag_shapes import robot
    from topomem.io.datasets.writebag import write_messages

    write_messages(tmp_path / "b", robot("sqlite3", n=50), "sqlite3")
    r = CliRunner().invoke(app, ["map", str(tmp_path / "b"), "--out", str(tmp_path / "o"), "--odometry", "wheel",
                                 "--rrd", str(tmp_path / "run.rrd")])
    assert r.exit_code == 0, r.output
    got = read_recording(tmp_path / "run.rrd")
    mem = Memory.load(tmp_path / "o" / "map.db")
    n = json.loads((tmp_path / "o" / "metrics.json").read_text())["frames"]
    assert len(got["/run/estimate:Points2D:positions"]) == n == len(got["/run/truth:Points2D:positions"])
    assert len(got["/map/places:Points2D:positions"][0]) == mem.episodic.n_nodes
    assert len(got["/map/regions:Points2D:labels"][0]) == mem.semantic.n_nodes
    assert set(got["/map/regions:Points2D:labels"][0]) == {d.get("label") or "unlabelled" for _, d in
                                                           mem.to_networkx("semantic").nodes(data=True)}
    assert len(got["/map/laser_hits:Points2D:positions"][0]) == len(mem.field_)
    assert got["/map/edges:LineStrips2D:strips"] and got["/run/estimate_path:LineStrips2D:strips"]
    parts = got["/run/particles:Points2D:positions"]
    assert len(parts) == n and 0 < len(parts[-1]) <= 200
    assert got["/camera:Image:buffer"]  # the learning pass's snapshots
    # the estimate logged is the one frames.csv holds
    last = (tmp_path / "o" / "frames.csv").read_text().splitlines()
    head = last[0].split(",")
    row = last[-1].split(",")
    ex, ey = float(row[head.index("est_x")]), float(row[head.index("est_y")])
    assert got["/run/estimate:Points2D:positions"][-1][0] == pytest.approx([ex, ey], abs=1e-5)


def test_rrd_errors(tmp_path):
    from test_rosbag_shapes import robot
    from topomem.io.datasets.writebag import write_messages

    write_messages(tmp_path / "b", robot("sqlite3", n=45), "sqlite3")
    r = CliRunner().invoke(app, ["map", str(tmp_path / "b"), "--out", str(tmp_path / "o"),
                                 "--rrd", str(tmp_path / "no" / "such" / "dir" / "run.rrd")])
    assert r.exit_code == 2 and "error: --rrd" in r.output and "existing folder" in r.output
    assert not (tmp_path / "o").exists()  # refused before anything ran
