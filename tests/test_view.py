"""--rrd writes a recording for the rerun viewer; read back headless, it holds the map's places,
edges, regions and laser hits (as the map grows, and as it ended), and per frame the estimate, the
truth, the particles and the camera. --view streams the same to a viewer: here a file sink stands
in for the viewer's connection, so no GUI is needed; a viewer that cannot start is one line, exit 2."""

import json

import pytest
from typer.testing import CliRunner

pytest.importorskip("rerun")
pytest.importorskip("rosbags")

from topomem.cli import app  # noqa: E402
from topomem.memory import Memory  # noqa: E402
from topomem.eval.view import CAMERA_EVERY, read_recording  # noqa: E402



def test_rrd_of_a_bag_run(tmp_path, monkeypatch):
    from test_rosbag_shapes import robot
    import topomem.eval.view as view
    from topomem.io.datasets.writebag import write_messages

    monkeypatch.setattr(view, "MAP_EVERY", 10)

    write_messages(tmp_path / "b", robot("sqlite3", n=50), "sqlite3")
    r = CliRunner().invoke(app, ["map", str(tmp_path / "b"), "--out", str(tmp_path / "o"), "--odometry", "wheel",
                                 "--rrd", str(tmp_path / "run.rrd")])
    assert r.exit_code == 0, r.output
    got = read_recording(tmp_path / "run.rrd", static=False)  # on the frame timeline
    end = read_recording(tmp_path / "run.rrd", static=True)  # the whole paths
    end.update({k: v[-1:] for k, v in got.items() if k.startswith("/map/")})  # the map as it ended, last
    mem = Memory.load(tmp_path / "o" / "map.db")
    n = json.loads((tmp_path / "o" / "metrics.json").read_text())["frames"]
    assert len(got["/run/estimate:Points2D:positions"]) == n == len(got["/run/truth:Points2D:positions"])
    assert len(end["/map/places:Points2D:positions"][0]) == mem.episodic.n_nodes
    assert len(end["/map/regions:Points2D:labels"][0]) == mem.semantic.n_nodes
    assert set(end["/map/regions:Points2D:labels"][0]) == {d.get("label") or "unlabelled" for _, d in
                                                           mem.to_networkx("semantic").nodes(data=True)}
    assert len(end["/map/laser_hits:Points2D:positions"][0]) == len(mem.field_)
    assert end["/map/edges:LineStrips2D:strips"] and end["/run/estimate_path:LineStrips2D:strips"]
    parts = got["/run/particles:Points2D:positions"]
    assert len(parts) == n and 0 < len(parts[-1]) <= 200
    # the current camera frame every CAMERA_EVERY frames (and the learning pass's snapshots)
    assert len(got["/camera:Image:buffer"]) >= n // CAMERA_EVERY
    # the map as it grew: a picture every MAP_EVERY (here 10) frames of the learning pass
    growing = [len(p) for p in got["/map/places:Points2D:positions"]][:-1]  # (the last: the map as it ended)
    assert len(growing) == -(-n // 10) and growing[0] == 1 and growing == sorted(growing) and growing[-1] > 1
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


def bag(tmp_path, n=50):
    from test_rosbag_shapes import robot
    from topomem.io.datasets.writebag import write_messages

    write_messages(tmp_path / "b", robot("sqlite3", n=n), "sqlite3")
    return tmp_path / "b"


def test_view_streams_what_the_recording_holds(tmp_path, monkeypatch):
    import rerun as rr

    import topomem.eval.view as view

    sent = []

    def sink(rr_module, rec):  # the viewer's connection, replaced by a file
        sent.append(tmp_path / "viewer.rrd")
        return rr.FileSink(str(sent[-1]))

    monkeypatch.setattr(view, "viewer_sink", sink)
    r = CliRunner().invoke(app, ["map", str(bag(tmp_path)), "--out", str(tmp_path / "o"), "--odometry", "wheel",
                                 "--view", "--rrd", str(tmp_path / "run.rrd")])
    assert r.exit_code == 0, r.output
    assert sent, "--view never asked for a viewer"
    live, rec = read_recording(sent[0]), read_recording(tmp_path / "run.rrd")
    n = json.loads((tmp_path / "o" / "metrics.json").read_text())["frames"]
    assert len(live["/run/estimate:Points2D:positions"]) == n  # the view received every frame
    assert live.keys() == rec.keys() and live["/map/places:Points2D:positions"] == rec["/map/places:Points2D:positions"]
    # --view alone: no file beside the viewer
    r = CliRunner().invoke(app, ["eval", str(tmp_path / "b"), "--map", str(tmp_path / "o" / "map.db"),
                                 "--out", str(tmp_path / "e"), "--view"])
    assert r.exit_code == 0, r.output
    assert len(sent) == 2 and len(read_recording(sent[1])["/run/estimate:Points2D:positions"]) == n
    assert not list(tmp_path.glob("e/*.rrd"))


def test_view_without_a_viewer_is_one_line_and_exit_2(tmp_path, monkeypatch):
    b = bag(tmp_path, n=45)
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))  # no rerun viewer executable to spawn
    r = CliRunner().invoke(app, ["map", str(b), "--out", str(tmp_path / "o"), "--view", "--rrd",
                                 str(tmp_path / "run.rrd")])
    assert r.exit_code == 2 and r.output.startswith("error: --view: no rerun viewer could be started"), r.output
    assert len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists() and not (tmp_path / "run.rrd").exists()  # nothing written
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # a port nothing listens on
    monkeypatch.setenv("TOPOMEM_VIEWER", f"rerun+http://127.0.0.1:{port}/relay")
    r = CliRunner().invoke(app, ["lifelong", "sim:office", "--laps", "1", "--features", "cheap", "--out",
                                 str(tmp_path / "l"), "--view"])
    assert r.exit_code == 2 and "error: --view: no viewer listens at" in r.output, r.output
    assert not (tmp_path / "l").exists()


def test_without_rerun_sdk_view_and_rrd_are_one_line(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun fails
    for opt in (["--view"], ["--rrd", str(tmp_path / "x.rrd")]):
        r = CliRunner().invoke(app, ["map", "sim:office", "--out", str(tmp_path / "o"), *opt])
        assert r.exit_code == 2 and "need rerun-sdk" in r.output and len(r.output.strip().splitlines()) == 1, r.output
        assert not (tmp_path / "o").exists()


def test_lifelong_and_navigate_bench_record(tmp_path):
    r = CliRunner().invoke(app, ["lifelong", "sim:office", "--laps", "1", "--features", "cheap", "--out",
                                 str(tmp_path / "l"), "--rrd", str(tmp_path / "l.rrd")])
    assert r.exit_code == 0, r.output
    got = read_recording(tmp_path / "l.rrd")
    frames = (tmp_path / "l" / "frames.csv").read_text().count("\n") - 1
    assert len(got["/run/estimate:Points2D:positions"]) == frames > 0
    mem = Memory.load(tmp_path / "l" / "map.db")
    assert len(got["/map/places:Points2D:positions"][-1]) == mem.episodic.n_nodes  # the map as it ended
    r = CliRunner().invoke(app, ["navigate-bench", "sim:office", "--tasks", "2", "--rrd", str(tmp_path / "n.rrd"),
                                 "--json"])
    assert r.exit_code == 0, r.output
    got = read_recording(tmp_path / "n.rrd")
    assert len(got["/run/route:LineStrips2D:strips"]) >= 2  # at least a planned route per task
    assert len(got["/run/driven:LineStrips2D:strips"]) >= 2
    assert got["/map/walls:Points2D:positions"][0] and got["/map/places:Points2D:positions"][0]
