"""A lifelong run's lap commit as a failing machine and a careless user meet it: a crash at every
write of a lap, two writers into one folder, --resume with other options, hand-damaged state."""

import builtins
import csv
import json
import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

import topomem.eval.lifelong as lifelong
from topomem.io import store
from topomem.cli import app
from topomem.io.folderlock import FolderLocked, folder_lock
from topomem.eval.lifelong import FRAME_COLUMNS, LAP_COLUMNS, Lifelong

runner = CliRunner()
TIMING = ("ms_per_frame_median", "ms_per_frame_p99")
RUN = dict(features="cheap", seed=2)


class Crash(BaseException):
    """A kill: nothing in topomem catches a BaseException that is not its own."""


def read_rows(path):
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


def lap_rows(out):
    rows = read_rows(out / "laps.csv")
    keep = [i for i, c in enumerate(rows[0]) if c not in TIMING]
    return [[r[i] for i in keep] for r in rows]


def frame_rows(out):
    ms = FRAME_COLUMNS.index("ms")
    return [r[:ms] + r[ms + 1:] for r in read_rows(out / "frames.csv")]


def map_state(path):
    meta, arrays = store.map_state(store.load_memory(path))
    return json.dumps(meta, sort_keys=True), {k: v.tobytes() + str(v.shape).encode() for k, v in arrays.items()}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The uninterrupted two-lap run, and a folder committed after its first lap."""
    whole = tmp_path_factory.mktemp("whole")
    Lifelong("sim:office", laps=2, **RUN).run(whole)
    lap1 = tmp_path_factory.mktemp("lap1")
    Lifelong("sim:office", laps=2, **RUN).run(lap1, stop_after=1)
    return whole, lap1


WRITES = [(os, "replace"), (os, "fsync"), (sqlite3, "connect"), (lifelong, "open")]


def _crashing(monkeypatch, at, calls):
    """Every file write of the lap's code path counted; the call number `at` raises Crash instead
    of happening (None: count only)."""
    def wrap(name, real):
        def f(*a, **kw):
            calls.append(name)
            if at is not None and len(calls) == at + 1:
                raise Crash(name)
            return real(*a, **kw)
        return f

    for mod, name in WRITES:
        real = builtins.open if name == "open" else getattr(mod, name)
        monkeypatch.setattr(mod, name, wrap(name, real), raising=False)


def test_a_crash_at_every_write_of_a_lap_resumes_to_the_uninterrupted_run(runs, tmp_path, monkeypatch):
    whole, lap1 = runs
    calls: list = []
    probe = tmp_path / "probe"
    shutil.copytree(lap1, probe)
    run = Lifelong.load(probe)
    with monkeypatch.context() as m:
        _crashing(m, None, calls)
        run.run(probe)
    n = len(calls)
    assert n >= 8 and calls.count("replace") >= 2 and "connect" in calls, calls
    want_laps, want_frames, want_map = lap_rows(whole), frame_rows(whole), map_state(whole / "map.db")
    for at in range(n):
        out = tmp_path / f"at{at}"
        shutil.copytree(lap1, out)
        run = Lifelong.load(out)
        seen: list = []
        with monkeypatch.context() as m:
            _crashing(m, at, seen)
            with pytest.raises(Crash):
                run.run(out)
        back = Lifelong.load(out)  # whichever of map.db and lifelong.json the crash left newer
        assert back.lap_ in (1, 2), (at, calls[at])
        back.run(out)
        where = f"crash at write {at} ({calls[at]})"
        assert lap_rows(out) == want_laps, where
        assert frame_rows(out) == want_frames, where
        assert map_state(out / "map.db") == want_map, where
        assert json.loads((out / "lifelong.json").read_text())["lap"] == 2, where


def test_the_run_state_is_committed_inside_the_map(runs, tmp_path):
    # lifelong.json one lap behind map.db (a kill between the two writes): the map's copy wins
    whole, lap1 = runs
    out = tmp_path / "behind"
    shutil.copytree(whole, out)
    shutil.copy(lap1 / "lifelong.json", out / "lifelong.json")
    back = Lifelong.load(out)
    assert back.lap_ == 2 and back.rows_ == Lifelong.load(whole).rows_


def test_a_crash_before_the_first_commit_says_so(tmp_path, monkeypatch):
    out = tmp_path / "first"
    with monkeypatch.context() as m:
        _crashing(m, 2, [])
        with pytest.raises(Crash):
            Lifelong("sim:office", laps=1, **RUN).run(out)
    r = runner.invoke(app, ["lifelong", "sim:office", "--laps", "1", "--out", str(out), "--resume"])
    assert r.exit_code == 2 and "holds no lifelong.json" in r.output


def test_a_second_writer_is_refused_with_one_line(tmp_path):
    out = tmp_path / "busy"
    out.mkdir()
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys; from topomem.io.folderlock import folder_lock\n"
         f"with folder_lock({str(out)!r}):\n print('held', flush=True); sys.stdin.read()"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=dict(os.environ))
    try:
        assert holder.stdout.readline().strip() == "held"
        r = runner.invoke(app, ["lifelong", "sim:office", "--laps", "1", "--features", "cheap", "--out", str(out)])
        assert r.exit_code == 2 and r.output.startswith("error:") and "another topomem run" in r.output, r.output
        assert len(r.output.strip().splitlines()) == 1
        assert sorted(p.name for p in out.iterdir()) == [".topomem.lock"]  # nothing written
        with pytest.raises(FolderLocked):
            Lifelong("sim:office", laps=1, **RUN).run(out)
    finally:
        holder.communicate("")
    # released when the holder exits: the run goes ahead
    r = runner.invoke(app, ["lifelong", "sim:office", "--laps", "1", "--features", "cheap", "--out", str(out)])
    assert r.exit_code == 0, r.output


def test_the_lock_is_reentrant_in_one_thread_and_refuses_another(tmp_path):
    import threading

    got = []
    with folder_lock(tmp_path):
        with folder_lock(tmp_path):
            pass

        def other():
            try:
                with folder_lock(tmp_path):
                    got.append("held")
            except FolderLocked:
                got.append("refused")
        t = threading.Thread(target=other)
        t.start()
        t.join()
    assert got == ["refused"]
    with folder_lock(tmp_path):  # released
        pass


@pytest.mark.parametrize("args, flag", [
    (["sim:office:seed=3"], "WORLD"),
    (["sim:office", "--seed", "3"], "--seed"),
    (["sim:office", "--conditions", "night"], "--conditions"),
    (["sim:office", "--odometry-noise", "1"], "--odometry-noise"),
    (["sim:office", "--change-at", "1"], "--change-at"),
    (["sim:office", "--features", "camera"], "--features"),
])
def test_resume_refuses_options_other_than_the_saved_runs(runs, tmp_path, args, flag):
    _, lap1 = runs
    out = tmp_path / "r"
    shutil.copytree(lap1, out)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    r = runner.invoke(app, ["lifelong", *args, "--laps", "3", "--out", str(out), "--resume"])
    assert r.exit_code == 2 and r.output.startswith("error:") and flag in r.output, r.output
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file() and p.name != ".topomem.lock"} == \
        {k: v for k, v in before.items() if k != ".topomem.lock"}


def test_resume_with_the_saved_options_given_goes_ahead(runs, tmp_path):
    _, lap1 = runs
    out = tmp_path / "r"
    shutil.copytree(lap1, out)
    r = runner.invoke(app, ["lifelong", "sim:office", "--laps", "2", "--seed", "2", "--features", "cheap",
                            "--conditions", "cloudy,sunny,night", "--out", str(out), "--resume", "--json"])
    assert r.exit_code == 0, r.output
    assert [row["lap"] for row in json.loads(r.stdout)["laps"]] == [1, 2]


def _edit_json(out, edit):
    f = out / "lifelong.json"
    state = json.loads(f.read_text())
    text = edit(state)
    f.write_text(text if isinstance(text, str) else json.dumps(state))


@pytest.mark.parametrize("edit, message", [
    (lambda s: json.dumps(s).replace('"lap": 1', '"lap": Infinity', 1), "Infinity"),
    (lambda s: s.__setitem__("rows", "abc"), "'rows'"),
    (lambda s: s.__setitem__("lap", -5), "'lap'"),
    (lambda s: s.__setitem__("lap", 1.5), "'lap'"),
    (lambda s: s.__setitem__("pose", [0, "x", 0]), "'pose'"),
    (lambda s: s["rows"][0].__setitem__("accuracy_0.1m", 7), "accuracy"),
    (lambda s: s.__setitem__("truth", [[1, 0, 0, 1], [1, 0, 0, 1]]), "'truth'"),
    (lambda s: s["params"].__setitem__("seed", 9), "different runs"),
    (lambda s: s.__setitem__("lap", 2), "'rows'"),
    (lambda s: "{" * 100000, "damaged"),
    (lambda s: "[1, 2", "damaged"),
])
def test_a_damaged_lifelong_json_is_refused_before_anything_is_wiped(runs, tmp_path, edit, message):
    _, lap1 = runs
    out = tmp_path / "d"
    shutil.copytree(lap1, out)
    _edit_json(out, edit)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    r = runner.invoke(app, ["lifelong", "sim:office", "--laps", "2", "--out", str(out), "--resume"])
    assert r.exit_code == 2 and r.output.startswith("error:") and message in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    after.pop(".topomem.lock", None)
    before.pop(".topomem.lock", None)
    assert after == before


def test_a_map_without_the_run_state_needs_a_lifelong_json_of_its_lap(runs, tmp_path):
    """A folder written before the state went into map.db: lifelong.json is the state, and one
    that lags the map is refused (before, it relearned a lap or failed with time running backwards)."""
    from test_store import _resign

    whole, lap1 = runs
    out = tmp_path / "old"
    shutil.copytree(whole, out)
    _resign(out / "map.db", lambda meta: meta.pop("lifelong"))
    assert Lifelong.load(out).lap_ == 2  # its own lap's lifelong.json: resumes
    shutil.copy(lap1 / "lifelong.json", out / "lifelong.json")
    with pytest.raises(ValueError, match="has learned .* frames"):
        Lifelong.load(out)
