"""The command line and the readers, end to end."""

import gzip
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from topomem import Memory
from topomem.cli import app
from topomem.io.datasets import open_source
from topomem.io.datasets.sources import read_carmen

from conftest import DATA  # noqa: E402

needs_data = pytest.mark.needs_data  # skipped without the data, a failure in CI (conftest.py)
runner = CliRunner()


def write_carmen(path, n=30, gz=False):
    lines = ["# message formats defined: ODOM FLASER", "PARAM robot_frontlaser_offset 0.0 nohost 0"]
    for i in range(n):
        t = 0.2 * i
        lines.append(f"ODOM {0.1 * i:.3f} 0.0 0.0 0.5 0 0 {t - 0.05:.3f} host {t:.3f}")
        ranges = " ".join(f"{2.0 + np.sin(k / 10 + 0.1 * i):.3f}" for k in range(180))
        lines.append(f"FLASER 180 {ranges} {0.1 * i + 0.01:.3f} 0.02 0.0 {0.1 * i:.3f} 0.0 0.0 {t:.3f} host {t:.3f}")
    text = "\n".join(lines) + "\n"
    if gz:
        with gzip.open(path, "wt") as fh:
            fh.write(text)
    else:
        Path(path).write_text(text)


def test_carmen_reader_round_trip(tmp_path):
    write_carmen(tmp_path / "a.log", gz=True)
    d = read_carmen(tmp_path / "a.log")
    assert d["ranges"].shape == (30, 180)
    assert d["poses"][3] == pytest.approx([0.31, 0.02, 0.0])
    # ODOM interpolated at the scan time: halfway between two odometry lines
    assert d["odometry"][3, 0] == pytest.approx(0.3 + 0.025, abs=1e-6)
    (tmp_path / "bad.log").write_text("FLASER 180 1 2 3\n")
    with pytest.raises(ValueError, match="malformed FLASER"):
        read_carmen(tmp_path / "bad.log")


def test_map_info_plot_eval_on_a_small_log(tmp_path):
    write_carmen(tmp_path / "run.log", n=60)
    r = runner.invoke(app, ["map", str(tmp_path / "run.log"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    for key in ("source", "frames", "epmn", "smn", "timing", "params", "version"):
        assert key in m
    assert m["frames"] == 60 and m["smn"]["label_accuracy"] is None
    t = m["timing"]  # the memory's share of the learning pass is reported
    assert 0 < t["memory_ms_per_frame_median"] <= t["ms_per_frame_median"]
    assert 0 < t["memory_s_total"] < t["learning_s_total"]
    assert {"nodes", "edges", "tqe", "position_error_m", "accuracy_0.1m"} <= set(m["epmn"])
    assert (tmp_path / "o" / "figures" / "map.png").stat().st_size > 1000
    rows = (tmp_path / "o" / "frames.csv").read_text().splitlines()
    assert len(rows) == 61 and "episodic_node" in rows[0]
    assert Memory.load(tmp_path / "o" / "map.db").n_frames_ == 60
    r = runner.invoke(app, ["info", str(tmp_path / "o" / "map.db")])
    assert r.exit_code == 0 and "places" in r.output
    r = runner.invoke(app, ["plot", str(tmp_path / "o" / "map.db"), "--out", str(tmp_path / "p")])
    assert r.exit_code == 0 and (tmp_path / "p" / "map.png").is_file()
    r = runner.invoke(app, ["eval", str(tmp_path / "run.log"), "--map", str(tmp_path / "o" / "map.db"),
                            "--out", str(tmp_path / "e")])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "e" / "metrics.json").read_text())["epmn"]["accuracy_0.25m"] > 0.9


def test_clear_errors(tmp_path):
    r = runner.invoke(app, ["map", str(tmp_path / "nope"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "not found" in r.output
    (tmp_path / "x.txt").write_text("hello\n")
    r = runner.invoke(app, ["map", str(tmp_path / "x.txt"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "unknown source format" in r.output
    (tmp_path / "bad.db").write_bytes(b"junk" * 100)
    r = runner.invoke(app, ["info", str(tmp_path / "bad.db")])
    assert r.exit_code == 2 and "not a readable topomem map" in r.output
    r = runner.invoke(app, ["map", "sim:mars", "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "unknown simulated world" in r.output


def test_sim_source_frames():
    src = open_source("sim:office:laps=1:seed=2")
    frames = [f for _, f in zip(range(5), src.frames())]
    assert frames[0].image.shape == (48, 64, 3) and frames[0].laser.shape == (180,)
    assert all(f.label is not None for f in frames)
    again = [f for _, f in zip(range(5), open_source("sim:office:laps=1:seed=2").frames())]
    assert all(np.array_equal(a.image, b.image) for a, b in zip(frames, again))


@needs_data
@pytest.mark.parametrize("log", ["intel-corrected.log.gz", "freiburg-079-corrected.log.gz"])
def test_carmen_logs_map(tmp_path, log):
    r = runner.invoke(app, ["map", str(DATA / "carmen" / log), "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["frames"] == {"intel-corrected.log.gz": 910, "freiburg-079-corrected.log.gz": 4791}[log]
    assert m["epmn"]["accuracy_0.5m"] > 0.8 and m["smn"]["label_accuracy"] is None


def _circle_source(name, n, radius, centre=(0.0, 0.0)):
    from topomem.io.datasets.sources import Source
    from topomem.model.frame import Frame

    def frames():
        for i in range(n):
            a = 2 * np.pi * i / n
            p = np.array([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a), a + np.pi / 2])
            f = np.concatenate([np.sin(p[:2, None] * np.arange(1, 5)).ravel(), [1.0]])
            yield Frame(i, 0.2 * i, p, p.copy(), label="ring", features=f)

    return Source(name, "test", n, frames)


def test_eval_reports_what_lies_on_the_map():
    from topomem.eval.metrics import Featurizer, inference_pass, learn_pass

    mem = Memory()
    fz = Featurizer()
    learned = learn_pass(mem, _circle_source("a", 400, 4.0), fz)
    own, _ = inference_pass(mem, _circle_source("a", 400, 4.0), learned, fz)
    assert own["epmn"]["on_map_share"] == 1.0 and own["epmn"]["accuracy_0.1m"] > 0.9
    # another run: the same ring, then a ring 20 m away that the map never saw
    from itertools import chain

    near, far = _circle_source("b", 300, 4.0), _circle_source("c", 300, 4.0, centre=(20.0, 0.0))
    both = _circle_source("bc", 600, 4.0)
    both.frames = lambda: (dataclasses_replace(f, i) for i, f in enumerate(chain(near.frames(), far.frames())))
    other, _ = inference_pass(mem, both, None, fz)
    assert other["epmn"]["on_map_share"] == pytest.approx(0.5)
    assert other["epmn"]["accuracy_0.1m"] < 0.55
    assert other["epmn"]["accuracy_0.1m_on_map"] > 0.9
    assert other["timing"]["ms_per_frame_median"] > 0


def dataclasses_replace(frame, i):
    import dataclasses

    return dataclasses.replace(frame, index=i)


def test_node_truth_is_the_mean_true_position_of_won_frames():
    from topomem.eval.metrics import Pass, node_truth

    poses = [(0, 0), (2, 0), (5, 5), (1, 1)]
    learned = Pass()
    for place, xy in zip([7, 7, 3, 7], poses):
        learned.won(place, np.array(xy, float))
    truth = node_truth(learned)
    assert list(truth) == [3, 7]
    assert truth[7] == pytest.approx([1.0, 1 / 3]) and truth[3] == pytest.approx([5.0, 5.0])


def test_cold_folder_with_real_images_uses_them(tmp_path):
    from PIL import Image

    seq = tmp_path / "seq_with_images"
    (seq / "std_cam").mkdir(parents=True)
    lines = []
    rng = np.random.default_rng(0)
    for i in range(12):
        name = f"t{1000 + 0.2 * i:.6f}_x{0.05 * i:.6f}_y0.000000_a0.000000.jpeg"
        Image.fromarray(rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)).save(seq / "std_cam" / name)
        lines.append(f"{name} {'CR-A' if i < 6 else 'KT'}")
    (seq / "places.lst").write_text("\n".join(lines) + "\n")
    src = open_source(str(seq))
    assert src.kind == "cold-images" and src.n_frames == 12
    frames = list(src.frames())
    assert frames[3].image.shape == (48, 64, 3) and frames[3].label == "CR-A"
    assert frames[3].pose == pytest.approx([0.15, 0.0, 0.0]) and frames[3].time == pytest.approx(0.6)
    expect = np.asarray(Image.open(seq / "std_cam" / lines[3].split()[0]).convert("RGB").resize((64, 48), Image.BILINEAR))
    assert np.array_equal(frames[3].image, expect)
    r = runner.invoke(app, ["map", str(seq), "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["kind"] == "cold-images"


def test_cold_folder_errors(tmp_path):
    seq = tmp_path / "s"
    seq.mkdir()
    (seq / "places.lst").write_text("t1.0_x0.0_y0.0_a0.0.jpeg CR-A\nnot a cold line\n")
    with pytest.raises(ValueError, match=r"places.lst:2: expected"):
        open_source(str(seq))
    (seq / "places.lst").write_text("t1.0_x0.0_y0.0_a0.0.jpeg CR-A\n")
    with pytest.raises(FileNotFoundError, match="no std_cam/ images and no map/map.yaml"):
        open_source(str(seq))


def test_map_writes_growth_csv(tmp_path):
    write_carmen(tmp_path / "run.log", n=40)
    r = runner.invoke(app, ["map", str(tmp_path / "run.log"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    rows = (tmp_path / "o" / "growth.csv").read_text().splitlines()
    assert rows[0] == "frame,episodic_nodes,semantic_nodes" and len(rows) == 41
    last = rows[-1].split(",")
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    # the count after the last frame; pruning at the end of the pass may remove a node after it
    assert int(last[0]) == 39 and int(last[1]) >= m["epmn"]["nodes"]
