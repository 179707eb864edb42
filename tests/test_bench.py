"""`topomem bench`: rows of a tiny bench, serially, with joblib workers and on a Dask cluster."""

import csv
import json

import pytest
from typer.testing import CliRunner

from topomem.eval.bench import COLUMNS, BenchConfig, expand_worlds, run_bench, summarize_rows
from topomem.cli import app

runner = CliRunner()

WORLDS = ["sim:office:seed=1-2:speed=2"]  # two tiny worlds
CFG = BenchConfig(sensors="camera", tasks=1, starts=2, max_frames=120, nav_steps=25)


def _rows(result):
    """The rows without their wall time, the one column that may differ between runs."""
    return [{k: v for k, v in r.items() if k != "seconds"} for r in result["rows"]]


@pytest.fixture(scope="module")
def serial():
    return run_bench(WORLDS, CFG)


def test_a_tiny_bench_has_a_row_per_world_and_a_summary(serial):
    rows = serial["rows"]
    assert [r["world"] for r in rows] == ["sim:office:seed=1:speed=2", "sim:office:seed=2:speed=2"]
    for r in rows:
        assert list(r) == list(COLUMNS)
        assert r["sensors"] == "camera" and r["frames"] == 120 and r["starts"] == 2 and r["nav_tasks"] == 1
        for k in ("epmn_accuracy_0.1m", "smn_label_accuracy", "track_accuracy_0.25m", "reloc_within_30",
                  "reloc_false_localized", "run2_false_localized", "nav_success"):
            assert 0.0 <= r[k] <= 1.0, k
    s = serial["summary"]["easy"]
    assert s["worlds"] == 2
    a, b = (r["epmn_accuracy_0.1m"] for r in rows)
    assert s["mean"]["epmn_accuracy_0.1m"] == pytest.approx((a + b) / 2)
    assert s["worst"]["epmn_accuracy_0.1m"]["value"] == min(a, b)


def test_rows_are_the_same_with_joblib_workers(serial):
    assert _rows(run_bench(WORLDS, CFG, jobs=2)) == _rows(serial)


def test_rows_are_the_same_on_a_dask_cluster(serial):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cl:
        got = run_bench(WORLDS, CFG, scheduler=cl.scheduler_address)
    assert _rows(got) == _rows(serial)


def test_world_ranges_and_bad_settings():
    assert expand_worlds(["sim:building:seed=1000-1002:rooms=6", "sim:office"]) == [
        "sim:building:seed=1000:rooms=6", "sim:building:seed=1001:rooms=6", "sim:building:seed=1002:rooms=6",
        "sim:office"]
    with pytest.raises(ValueError, match="backwards"):
        expand_worlds(["sim:office:seed=5-3"])
    with pytest.raises(ValueError, match="no worlds"):
        expand_worlds([])
    with pytest.raises(ValueError, match="start_frames"):
        BenchConfig(start_frames=10).validate()
    with pytest.raises(ValueError, match="sensors"):
        BenchConfig(sensors="sonar").validate()


def test_the_summary_keeps_each_camera_apart():
    rows = [{**{k: None for k in COLUMNS}, "world": f"w{i}", "camera": cam, "reloc_within_30": v}
            for i, (cam, v) in enumerate([("hard", 0.9), ("hard", 0.7), ("blind", 0.1)])]
    s = summarize_rows(rows)
    assert s["hard"]["mean"]["reloc_within_30"] == pytest.approx(0.8)
    assert s["hard"]["worst"]["reloc_within_30"] == {"world": "w1", "value": 0.7}
    assert s["blind"]["worlds"] == 1 and s["blind"]["mean"]["nav_success"] is None


def test_the_cli_writes_worlds_csv_and_json(tmp_path, serial):
    r = runner.invoke(app, ["bench", *WORLDS, "--sensors", "camera", "--tasks", "1", "--starts", "2",
                            "--max-frames", "120", "--nav-steps", "25", "--out", str(tmp_path), "--json"])
    assert r.exit_code == 0, r.output
    with open(tmp_path / "worlds.csv") as fh:
        table = list(csv.DictReader(fh))
    assert [t["world"] for t in table] == [row["world"] for row in serial["rows"]]
    for got, want in zip(table, _rows(serial)):  # the same rows as the library's
        assert {k: got[k] for k in want} == {k: "" if v is None else str(v) for k, v in want.items()}
    saved = json.loads((tmp_path / "bench.json").read_text())
    assert set(saved) >= {"rows", "summary", "config"}
    r = runner.invoke(app, ["bench", "sim:office:seed=3-1"])
    assert r.exit_code == 2 and "backwards" in r.output
