"""Every bad option, config or input file gives one line `error: ...` and exit 2, no traceback,
and leaves what is on disk as it was."""

import gzip
import json
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from topomem import Memory
from topomem.cli import app

runner = CliRunner()


def write_carmen(path, n=40):
    lines = []
    for i in range(n):
        t = 0.2 * i
        lines.append(f"ODOM {0.1 * i:.3f} 0.0 0.0 0.5 0 0 {t:.3f} host {t:.3f}")
        ranges = " ".join(f"{2.0 + np.sin(k / 10 + 0.1 * i):.3f}" for k in range(60))
        lines.append(f"FLASER 60 {ranges} {0.1 * i:.3f} 0.0 0.0 {0.1 * i:.3f} 0.0 0.0 {t:.3f} host {t:.3f}")
    Path(path).write_text("\n".join(lines) + "\n")
    return path


def cold_folder(root: Path) -> Path:
    """A tiny COLD folder without images: a 6 m x 4 m room, map.yaml, labels.json, align.json."""
    seq = root / "lab" / "seq1"
    (seq / "map").mkdir(parents=True)
    grid = np.full((80, 120), 254, np.uint8)
    grid[:2, :] = grid[-2:, :] = grid[:, :2] = grid[:, -2:] = 0
    Image.fromarray(grid).save(seq / "map" / "map.png")
    (seq / "map" / "map.yaml").write_text("image: map.png\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\n"
                                          "negate: 0\nfree_thresh: 0.196\n")
    outline = [[[0.2, 0.2, 0], [5.8, 0.2, 0]], [[5.8, 0.2, 0], [5.8, 3.8, 0]],
               [[5.8, 3.8, 0], [0.2, 3.8, 0]], [[0.2, 3.8, 0], [0.2, 0.2, 0]]]
    (seq / "map" / "labels.json").write_text(json.dumps({"rooms": {"1-CR-1": {"outline": outline}}}))
    (seq / "align.json").write_text(json.dumps({"theta_rad": 0.0, "tx": 0.0, "ty": 0.0}))
    lines = [f"t{1000 + 0.2 * i:.6f}_x{1.0 + 0.05 * i:.6f}_y2.000000_a0.000000.jpeg CR-A" for i in range(30)]
    (seq / "places.lst").write_text("\n".join(lines) + "\n")
    return seq


def assert_one_line_error(r, *needles):
    assert r.exit_code == 2, (r.exit_code, r.output, r.exception)
    assert "Traceback" not in r.output and (r.exception is None or isinstance(r.exception, SystemExit))
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), r.output
    for n in needles:
        assert n in r.output, r.output


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    return write_carmen(tmp_path_factory.mktemp("log") / "run.log")


@pytest.mark.parametrize("args, needles", [
    (["--seed", "-1"], ["--seed", ">= 0"]),
    (["--features", "bogus"], ["--features", "bogus"]),
    (["--odometry-noise", "-1"], ["--odometry-noise"]),
    (["--odometry-noise", "nan"], ["--odometry-noise"]),
    (["--odometry-noise", "inf"], ["--odometry-noise"]),
])
def test_bad_options(log, tmp_path, args, needles):
    r = runner.invoke(app, ["map", str(log), "--out", str(tmp_path / "o")] + args)
    assert_one_line_error(r, *needles)
    assert not (tmp_path / "o").exists()  # refused before anything was written


def test_out_that_is_a_file_empty_or_read_only(log, tmp_path):
    f = tmp_path / "file"
    f.write_text("keep me")
    assert_one_line_error(runner.invoke(app, ["map", str(log), "--out", str(f)]), "not a folder")
    assert f.read_text() == "keep me"
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        before = sorted(os.listdir("."))
        assert_one_line_error(runner.invoke(app, ["map", str(log), "--out", ""]), "--out is empty")
        assert sorted(os.listdir(".")) == before
    finally:
        os.chdir(cwd)
    # a folder that cannot be created (its parent is a file), on any account
    assert_one_line_error(runner.invoke(app, ["map", str(log), "--out", str(f / "o")]), "cannot write")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if not os.access(ro, os.W_OK):  # root may write anywhere: then the case above stands for it
            assert_one_line_error(runner.invoke(app, ["map", str(log), "--out", str(ro / "o")]), "cannot write")
            assert_one_line_error(runner.invoke(app, ["map", str(log), "--out", str(ro)]), "cannot write")
    finally:
        ro.chmod(0o700)


def _config(tmp_path, text, name="cfg.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("text, name, needles", [
    ("- 1\n- 2\n", "cfg.yaml", ["expected a mapping", "list"]),
    ("null\n", "cfg.yaml", ["expected a mapping", "NoneType"]),
    ("", "cfg.yaml", ["expected a mapping"]),
    ("a: [1, 2\n", "cfg.yaml", ["not valid YAML"]),
    ("{\"prune\": ", "cfg.json", ["not valid JSON"]),
    ('{"episodic": {"prune": "no"}}', "cfg.json", ["prune must be true or false"]),
    ('{"episodic": {"alpha1": true}}', "cfg.json", ["alpha1 must be a number"]),
    ('{"replay_depth": 1000000}', "cfg.json", ["replay_depth must be <= 100"]),
    ('{"batch_size": 2.5}', "cfg.json", ["batch_size must be an integer"]),
    ('{"params": [1]}', "cfg.json", ["expected a mapping"]),
    ('{"episodic": 3}', "cfg.json", ["must be a mapping"]),
])
def test_bad_configs(log, tmp_path, text, name, needles):
    cfg = _config(tmp_path, text, name)
    r = runner.invoke(app, ["map", str(log), "--out", str(tmp_path / "o"), "--config", str(cfg)])
    assert_one_line_error(r, *needles)


def test_truncated_gzip_log_and_negative_beam_count(tmp_path):
    text = write_carmen(tmp_path / "plain.log", n=400).read_text()
    with gzip.open(tmp_path / "run.log.gz", "wt") as fh:
        fh.write(text)
    data = (tmp_path / "run.log.gz").read_bytes()
    (tmp_path / "cut.log.gz").write_bytes(data[: len(data) // 2])
    assert_one_line_error(runner.invoke(app, ["map", str(tmp_path / "cut.log.gz"), "--out", str(tmp_path / "o")]),
                          "truncated or corrupt gzip")
    (tmp_path / "neg.log").write_text(text + "FLASER -5 1 2 3 0 0 0 0 0 0 99 host 99\n")
    assert_one_line_error(runner.invoke(app, ["map", str(tmp_path / "neg.log"), "--out", str(tmp_path / "o")]),
                          "neg.log:801: malformed FLASER")


def test_sim_speed_zero_and_bad_options(tmp_path):
    for spec, needle in (("sim:office:speed=0", "speed must be"), ("sim:office:laps=0", "laps must be"),
                         ("sim:office:laps=x", "bad sim:office option")):
        assert_one_line_error(runner.invoke(app, ["map", spec, "--out", str(tmp_path / "o")]), needle)


def _cold_broken(tmp_path, edit):
    seq = cold_folder(tmp_path)
    edit(seq)
    return runner.invoke(app, ["map", str(seq), "--out", str(tmp_path / "o")])


def test_the_tiny_cold_folder_maps(tmp_path):
    r = _cold_broken(tmp_path, lambda seq: None)
    assert r.exit_code == 0, r.output
    assert not (tmp_path / "o" / "INCOMPLETE").exists() and (tmp_path / "o" / "map.db").is_file()


@pytest.mark.parametrize("edit, needles", [
    (lambda s: (s / "map" / "map.png").write_bytes((s / "map" / "map.png").read_bytes()[:60]), ["map.png", "not a readable image"]),
    (lambda s: (s / "map" / "map.png").write_text("not a png"), ["not a readable image"]),
    (lambda s: (s / "map" / "map.yaml").write_text("image: map.png\nresolution: 0\norigin: [0, 0, 0]\n"), ["resolution must be"]),
    (lambda s: (s / "map" / "map.yaml").write_text("image: map.png\nresolution: -0.05\norigin: [0, 0, 0]\n"), ["resolution must be"]),
    (lambda s: (s / "map" / "map.yaml").write_text("image: ../../../../etc/passwd\nresolution: 0.05\n"), ["outside the map's folder"]),
    (lambda s: (s / "map" / "map.yaml").write_text("image: /etc/hostname\nresolution: 0.05\n"), ["outside the map's folder"]),
    (lambda s: (s / "map" / "map.yaml").write_text("[unclosed\n"), ["not a map_server YAML"]),
    (lambda s: (s / "align.json").write_text("[1, 2, 3]"), ["align.json", "theta_rad"]),
    (lambda s: (s / "align.json").write_text('{"theta_rad": "x", "tx": 0, "ty": 0}'), ["align.json"]),
    (lambda s: (s / "align.json").write_text('{"theta_rad": NaN, "tx": 0, "ty": 0}'), ["align.json", "finite"]),
    (lambda s: (s / "map" / "labels.json").write_text("[1]"), ["labels.json", "rooms"]),
    (lambda s: (s / "map" / "labels.json").write_text('{"rooms": {"1-CR-1": {"outline": [1, 2]}}}'), ["labels.json", "bad outline"]),
    (lambda s: (s / "map" / "labels.json").write_text('{"rooms": {"1-CR-1": {}}}'), ["labels.json", "bad outline"]),
    (lambda s: (s / "map" / "labels.json").write_text("{"), ["labels.json", "not valid JSON"]),
])
def test_broken_cold_folders(tmp_path, edit, needles):
    assert_one_line_error(_cold_broken(tmp_path, edit), *needles)


@pytest.mark.parametrize("content, needle", [(b"", "not a readable image"), (b"\xff\xd8\xff garbage", "not a readable image")])
def test_empty_or_corrupt_std_cam_images(tmp_path, content, needle):
    seq = tmp_path / "seq"
    (seq / "std_cam").mkdir(parents=True)
    names = [f"t{1000 + 0.2 * i:.6f}_x{0.05 * i:.6f}_y0.000000_a0.000000.jpeg" for i in range(8)]
    rng = np.random.default_rng(0)
    for n in names:
        Image.fromarray(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)).save(seq / "std_cam" / n)
    (seq / "std_cam" / names[5]).write_bytes(content)
    (seq / "places.lst").write_text("\n".join(f"{n} CR-A" for n in names) + "\n")
    r = runner.invoke(app, ["map", str(seq), "--out", str(tmp_path / "o")])
    assert_one_line_error(r, needle, names[5], "places.lst:6")
    # growth.csv streams: the five frames before the bad image were learned and written, and the
    # folder says it is not a complete result; no map, no metrics
    out = tmp_path / "o"
    assert (out / "INCOMPLETE").exists() and not (out / "map.db").exists() and not (out / "metrics.json").exists()
    lines = (out / "growth.csv").read_text().splitlines()
    assert lines[0] == "frame,episodic_nodes,semantic_nodes" and [ln.split(",")[0] for ln in lines[1:]] == list("01234")


def test_a_run_that_fails_before_writing_leaves_no_folder(tmp_path):
    r = runner.invoke(app, ["map", str(tmp_path / "no-such-source"), "--out", str(tmp_path / "o")])
    assert_one_line_error(r, "not found")
    assert not (tmp_path / "o").exists()
    (tmp_path / "keep").mkdir()
    (tmp_path / "keep" / "notes.txt").write_text("mine")
    r = runner.invoke(app, ["map", "sim:office:speed=0", "--out", str(tmp_path / "keep")])
    assert_one_line_error(r, "speed")
    assert sorted(p.name for p in (tmp_path / "keep").iterdir()) == ["notes.txt"]


def test_map_refuses_to_replace_a_map_without_force(log, tmp_path):
    out = tmp_path / "o"
    assert runner.invoke(app, ["map", str(log), "--out", str(out)]).exit_code == 0
    other = tmp_path / "other.log"
    write_carmen(other, n=25)
    before = (out / "map.db").read_bytes()
    assert_one_line_error(runner.invoke(app, ["map", str(other), "--out", str(out)]), "--force")
    assert (out / "map.db").read_bytes() == before and not (out / "INCOMPLETE").exists()
    r = runner.invoke(app, ["map", str(other), "--out", str(out), "--force"])
    assert r.exit_code == 0, r.output
    assert Memory.load(out / "map.db").n_frames_ == 25
    assert json.loads((out / "metrics.json").read_text())["frames"] == 25
    # eval never writes into a map's folder
    assert_one_line_error(runner.invoke(app, ["eval", str(log), "--map", str(out / "map.db"), "--out", str(out)]),
                          "holds a map.db")


def test_an_interrupted_map_leaves_the_folder_marked_incomplete(log, tmp_path, monkeypatch):
    import topomem.cli.runs as runs

    def interrupted(*a, **k):
        (tmp_path / "o" / "map.db").write_bytes(b"half")
        raise KeyboardInterrupt

    monkeypatch.setattr(runs, "run", interrupted)
    r = runner.invoke(app, ["map", str(log), "--out", str(tmp_path / "o")])
    assert r.exit_code != 0
    assert (tmp_path / "o" / "INCOMPLETE").is_file()
    monkeypatch.undo()
    r = runner.invoke(app, ["map", str(log), "--out", str(tmp_path / "o"), "--force"])
    assert r.exit_code == 0 and not (tmp_path / "o" / "INCOMPLETE").exists()


def test_bad_map_files_in_info(tmp_path):
    mem = Memory()
    for i in range(20):
        mem.observe(np.array([1.0, i % 3, 0.5]), (0.1 * i, 0.0))
    mem.save(tmp_path / "site#2.db")
    r = runner.invoke(app, ["info", str(tmp_path / "site#2.db")])
    assert r.exit_code == 0 and "20 frames" in r.output
    data = bytearray((tmp_path / "site#2.db").read_bytes())
    i = data.index(b"CREATE TABLE meta")
    data[i + 13 : i + 17] = b"metb"  # a schema byte changed: the meta table is now called metb
    (tmp_path / "schema.db").write_bytes(bytes(data))
    assert_one_line_error(runner.invoke(app, ["info", str(tmp_path / "schema.db")]), "schema.db")
    assert_one_line_error(runner.invoke(app, ["info", str(tmp_path)]), "not a regular file")


def test_a_one_frame_run_gives_one_place(tmp_path):
    write_carmen(tmp_path / "one.log", n=1)
    r = runner.invoke(app, ["map", str(tmp_path / "one.log"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["frames"] == 1 and m["epmn"]["nodes"] == 1 and m["smn"]["nodes"] == 1
