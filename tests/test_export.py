"""topomem export: TUM / KITTI trajectories that evo reads (its APE equals topomem's own), GraphML
of both layers read back by networkx, the laser map as map_server YAML + PGM read back by
topomem's own map reader; and map / eval writing trajectory.tum and truth.tum."""

import json
import math
import shutil
import subprocess

import networkx as nx
import numpy as np
import pytest
from typer.testing import CliRunner

pytest.importorskip("rosbags")

from topomem.cli import app  # noqa: E402
from topomem.io.export import ape_rmse, memory_graph, read_trajectories, write_tum  # noqa: E402
from topomem.memory import Memory  # noqa: E402
from topomem.sim.world import load_ros_map  # noqa: E402

from test_rosbag_shapes import robot, true_pose  # noqa: E402
from topomem.io.datasets.writebag import Messages, typestore, write_messages  # noqa: E402

N = 80


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A bag whose /odom drifts (heading error growing with distance) and whose truth is on
    /ground_truth, mapped with --odometry wheel."""
    tmp = tmp_path_factory.mktemp("export")
    m = Messages(typestore(2))
    msgs = [e for e in robot("sqlite3", n=N, odometry="none")]
    for i in range(N):
        ns = 10**9 + i * 200_000_000
        x, y, a = true_pose(i)
        msgs.append(("/ground_truth", "nav_msgs/msg/Odometry", ns, m.odometry(ns, "map", "base_link", x, y, a)))
        drift = 0.004 * i
        msgs.append(("/odom", "nav_msgs/msg/Odometry", ns,
                     m.odometry(ns, "odom", "base_footprint", x * math.cos(drift), x * math.sin(drift) + y, a + drift)))
    msgs.sort(key=lambda e: e[2])
    write_messages(tmp / "bag", msgs, "sqlite3")
    out = tmp / "run"
    r = CliRunner().invoke(app, ["map", str(tmp / "bag"), "--out", str(out), "--odometry", "wheel",
                                 "--truth", "/ground_truth"])
    assert r.exit_code == 0, r.output
    return out


def test_map_writes_trajectories(run):
    assert (run / "trajectory.tum").is_file() and (run / "truth.tum").is_file()
    t, est, truth = read_trajectories(run)
    lines = (run / "truth.tum").read_text().splitlines()
    assert len(lines) == len(t) == N
    x, y, a = true_pose(10)
    v = [float(s) for s in lines[10].split()]
    assert v[1:3] == pytest.approx([x, y], abs=1e-9) and 2 * math.atan2(v[6], v[7]) == pytest.approx(a, abs=1e-9)
    m = json.loads((run / "metrics.json").read_text())
    assert m["localization"]["ape_rmse_m"] == pytest.approx(ape_rmse(est, truth), abs=1e-12)


@pytest.mark.skipif(shutil.which("evo_ape") is None, reason="evo is not installed (pip install evo)")
def test_evo_ape_matches(run, tmp_path):
    r = CliRunner().invoke(app, ["export", str(run / "map.db"), "--format", "tum", "--out", str(tmp_path / "tum")])
    assert r.exit_code == 0, r.output
    m = json.loads((run / "metrics.json").read_text())
    rmse = evo_rmse(tmp_path / "tum" / "truth.tum", tmp_path / "tum" / "trajectory.tum", tmp_path)
    assert rmse == pytest.approx(m["localization"]["ape_rmse_m"], abs=1e-3)
    # another estimate (a wobble a rigid alignment cannot take out): evo and topomem agree on it too
    t, est, truth = read_trajectories(run)
    wobbly = truth + np.column_stack([0.2 * np.sin(np.arange(len(t)) / 3.0), np.zeros(len(t)), np.zeros(len(t))])
    write_tum(tmp_path / "wobbly.tum", t, wobbly)
    other = evo_rmse(tmp_path / "tum" / "truth.tum", tmp_path / "wobbly.tum", tmp_path)
    assert other == pytest.approx(ape_rmse(wobbly, truth), abs=1e-3) and abs(other - rmse) > 0.05


def evo_rmse(ref, est, cwd) -> float:
    p = subprocess.run(["evo_ape", "tum", str(ref), str(est), "-a"], capture_output=True, text=True, cwd=cwd,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    rmse = [float(line.split()[1]) for line in p.stdout.splitlines() if line.strip().startswith("rmse")]
    assert len(rmse) == 1
    return rmse[0]


def test_kitti(run, tmp_path):
    r = CliRunner().invoke(app, ["export", str(run), "--format", "kitti", "--out", str(tmp_path / "k")])
    assert r.exit_code == 0, r.output
    rows = np.loadtxt(tmp_path / "k" / "truth.txt")
    assert rows.shape == (N, 12)
    x, y, a = true_pose(20)
    assert rows[20, [3, 7]] == pytest.approx([x, y]) and rows[20, 0] == pytest.approx(math.cos(a))
    assert rows[20, 4] == pytest.approx(math.sin(a))
    assert len((tmp_path / "k" / "times.txt").read_text().split()) == N


def test_graphml_round_trip(run, tmp_path):
    r = CliRunner().invoke(app, ["export", str(run / "map.db"), "--format", "graphml", "--out", str(tmp_path / "m.graphml")])
    assert r.exit_code == 0, r.output
    mem = Memory.load(run / "map.db")
    back = nx.read_graphml(tmp_path / "m.graphml")
    ep, sm = mem.to_networkx("episodic"), mem.to_networkx("semantic")
    assert {n for n, d in back.nodes(data=True) if d["layer"] == "episodic"} == {f"p{n}" for n in ep}
    assert {n for n, d in back.nodes(data=True) if d["layer"] == "semantic"} == {f"r{n}" for n in sm}
    assert {(u, v) for u, v, d in back.edges(data=True) if d["kind"] == "episodic"} == \
        {(f"p{u}", f"p{v}") for u, v in ep.edges}
    assert {frozenset((u, v)) for u, v, d in back.edges(data=True) if d["kind"] == "semantic"} == \
        {frozenset((f"r{u}", f"r{v}")) for u, v in sm.edges}
    for n, d in ep.nodes(data=True):
        b = back.nodes[f"p{n}"]
        assert b.get("label") == d["label"] and b["x"] == pytest.approx(d["x"])
        assert (f"p{n}", f"r{d['region']}") in back.edges
    # edges whose age is None lose only that attribute
    none_age = [(u, v) for u, v, d in ep.edges(data=True) if d.get("age") is None]
    for u, v in none_age:
        assert "age" not in back.edges[f"p{u}", f"p{v}"]
    assert nx.write_graphml(memory_graph(mem), tmp_path / "again.graphml") is None


def test_map_server_round_trip(run, tmp_path):
    r = CliRunner().invoke(app, ["export", str(run / "map.db"), "--format", "map_server", "--out", str(tmp_path / "ms")])
    assert r.exit_code == 0, r.output
    mem = Memory.load(run / "map.db")
    world = load_ros_map(tmp_path / "ms" / "map.yaml")
    res = mem.field_.res_m
    cells = mem.field_.cells()
    centres = (cells + 0.5) * res
    assert world.resolution == pytest.approx(res)
    # every hit cell is occupied in the loaded map and no other cell is; the robot's path is free
    rows, cols, inside = world.cells(centres)
    assert inside.all() and world.occupied[rows, cols].all()
    assert world.occupied.sum() == len(np.unique(rows * 100_000 + cols)) == len(cells)
    pgm = (tmp_path / "ms" / "map.pgm").read_bytes()
    assert pgm.startswith(b"P5\n") and pgm.count(b"\x00") >= len(cells)
    path = np.array([true_pose(i)[:2] for i in range(N)])
    assert world.is_free(path).mean() > 0.9


def test_export_errors(tmp_path, run):
    r = CliRunner().invoke(app, ["export", str(run / "map.db"), "--format", "png", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "--format must be one of tum, kitti, graphml, map_server" in r.output
    r = CliRunner().invoke(app, ["export", str(tmp_path / "none.db"), "--format", "graphml", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "not found" in r.output
    (tmp_path / "lone").mkdir()
    shutil.copy(run / "map.db", tmp_path / "lone" / "map.db")
    r = CliRunner().invoke(app, ["export", str(tmp_path / "lone" / "map.db"), "--format", "tum", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "frames.csv not found" in r.output
