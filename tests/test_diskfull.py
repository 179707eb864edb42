"""A full disk or a failing write while `map` or `lifelong` saves: one line `error: ...`, exit 2,
and the files already there (the old map.db, the last lap's state and rows) untouched."""

import errno
import os
import sqlite3

import pytest
from typer.testing import CliRunner

from topomem.io import store
from topomem.cli import app

from test_cli_errors import assert_one_line_error, write_carmen

runner = CliRunner()


def full_disk(*_a, **_k):
    raise sqlite3.OperationalError("database or disk is full")


def no_space(*_a, **_k):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def files(folder):
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file() and p.name != ".topomem.lock"}


@pytest.mark.parametrize("where, fault, needle", [
    ("_write_readable", full_disk, "disk is full"),
    ("fsync", no_space, "No space left"),
])
def test_map_on_a_full_disk_keeps_the_old_map(tmp_path, monkeypatch, where, fault, needle):
    log = write_carmen(tmp_path / "run.log")
    out = tmp_path / "out"
    r = runner.invoke(app, ["map", str(log), "--out", str(out)])
    assert r.exit_code == 0, r.output
    old = (out / "map.db").read_bytes()
    with monkeypatch.context() as m:
        m.setattr(store, where, fault) if where != "fsync" else m.setattr(os, "fsync", fault)
        r = runner.invoke(app, ["map", str(log), "--out", str(out), "--force", "--seed", "3"])
    assert_one_line_error(r, needle)
    assert (out / "map.db").read_bytes() == old
    assert not [p for p in os.listdir(out) if ".tmp-" in p]
    store.load_memory(out / "map.db")


@pytest.mark.parametrize("where, fault, needle", [
    ("_write_readable", full_disk, "disk is full"),
    ("fsync", no_space, "No space left"),
])
def test_lifelong_on_a_full_disk_keeps_the_last_lap(tmp_path, monkeypatch, where, fault, needle):
    out = tmp_path / "run"
    args = ["lifelong", "sim:office", "--features", "cheap", "--out", str(out)]
    r = runner.invoke(app, args + ["--laps", "1"])
    assert r.exit_code == 0, r.output
    before = files(out)
    with monkeypatch.context() as m:
        m.setattr(store, where, fault) if where != "fsync" else m.setattr(os, "fsync", fault)
        r = runner.invoke(app, args + ["--laps", "2", "--resume"])
    assert_one_line_error(r, needle)
    after = files(out)
    for name in ("map.db", "lifelong.json", "laps.csv"):
        assert after[name] == before[name], name
    assert not [p for p in os.listdir(out) if ".tmp-" in p]
    r = runner.invoke(app, args + ["--laps", "2", "--resume", "--json"])  # room again: it goes on
    assert r.exit_code == 0, r.output
