"""A bag made from the simulator (drifting odometry on /tf, the truth on /ground_truth) mapped
with --odometry wheel localizes as well as the same run fed from the simulator directly; and
eval of a sim: source uses the map's world. Heavy (four CLI runs of 700 frames): run alone,
`flock /tmp/topomem-heavy.lock pytest tests/test_rosbag_drift.py`."""

import json

import pytest
from typer.testing import CliRunner

pytest.importorskip("rosbags")

from topomem.cli import app  # noqa: E402
from topomem.io.datasets import open_source  # noqa: E402
from topomem.io.datasets.writebag import write_bag  # noqa: E402

SPEC = "sim:office:speed=1"
NOISE = 1.0


def run(args):
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    return r


@pytest.fixture(scope="module")
def direct(tmp_path_factory):
    out = tmp_path_factory.mktemp("drift") / "sim"
    run(["map", SPEC, "--odometry-noise", str(NOISE), "--out", str(out)])
    return out


def test_bag_under_drift_matches_the_simulator(direct, tmp_path):
    write_bag(open_source(SPEC, odometry_noise=NOISE, seed=0), tmp_path / "bag", "sqlite3")
    run(["map", str(tmp_path / "bag"), "--odometry", "wheel", "--truth", "/ground_truth", "--out", str(tmp_path / "o")])
    sim = json.loads((direct / "metrics.json").read_text())["localization"]
    bag = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert bag["ground_truth"] == "/ground_truth" and bag["odometry"] == "wheel"
    loc = bag["localization"]
    assert loc["odometry_median_error_m"] > 1.0  # the drift is real: raw odometry is metres off
    assert loc["median_error_m"] <= 1.5 * sim["median_error_m"]
    assert loc["false_localized_share"] <= 0.005
    # the same bag, its odometry trusted as recorded: scored against the truth, and far worse
    run(["map", str(tmp_path / "bag"), "--truth", "/ground_truth", "--out", str(tmp_path / "r")])
    rec = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert rec["scored_against"].startswith("ground truth") and rec["epmn"]["accuracy_0.5m"] < \
        bag["epmn"]["accuracy_0.5m"]


def test_eval_uses_the_maps_world(direct, tmp_path):
    meta = json.loads((direct / "metrics.json").read_text())
    assert meta["world"] == {"source": SPEC, "from_map": False}
    r = run(["eval", SPEC, "--map", str(direct / "map.db"), "--odometry-noise", str(NOISE), "--out", str(tmp_path / "e"),
             "--seed", "5"])
    assert f"{SPEC} is localized in the map's world (office seed 0)" in r.output
    m = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert m["world"] == {"source": SPEC + ":seed=0", "from_map": True}
    assert m["localization"]["median_error_m"] < 0.5
