"""Keyed map signatures: a map signed with a key loads with it; one changed without the key, one
signed with another key or not signed at all is refused while a key is set."""

import json
import sqlite3

import numpy as np
import pytest
from typer.testing import CliRunner

from topomem import MapFileError, Memory
from topomem.io import store
from topomem.cli import app
from topomem.io.signing import ENV

from test_store import small_memory, state_of

runner = CliRunner()


@pytest.fixture(autouse=True)
def no_key_in_env(monkeypatch):
    monkeypatch.delenv(ENV, raising=False)


def _forge(path, edit):
    """An edit by someone without the key: the checksum recomputed, the old signature kept."""
    con = sqlite3.connect(path)
    meta = {k: json.loads(v) for k, v in con.execute("SELECT key, value FROM meta")}
    arrays = {n: np.frombuffer(b, dtype=np.dtype(d)).reshape(json.loads(s))
              for n, d, s, b in con.execute("SELECT name, dtype, shape, data FROM arrays")}
    meta.pop("checksum")
    signature = meta.pop("signature")
    edit(meta)
    con.execute("DELETE FROM meta")
    con.executemany("INSERT INTO meta VALUES (?, ?)", [(k, json.dumps(v)) for k, v in meta.items()])
    con.execute("INSERT INTO meta VALUES ('checksum', ?)", (json.dumps(store.map_checksum(meta, arrays)),))
    con.execute("INSERT INTO meta VALUES ('signature', ?)", (json.dumps(signature),))
    con.commit()
    con.close()


def test_signed_maps_load_with_their_key_only(tmp_path):
    mem = small_memory()
    mem.save(tmp_path / "signed.db", key="s3cret")
    mem.save(tmp_path / "plain.db")
    assert state_of(Memory.load(tmp_path / "signed.db", key="s3cret")) == state_of(mem)
    assert state_of(Memory.load(tmp_path / "signed.db")) == state_of(mem)  # no key: not checked
    with pytest.raises(MapFileError, match="does not match the map key"):
        Memory.load(tmp_path / "signed.db", key="other")
    with pytest.raises(MapFileError, match="not signed"):
        Memory.load(tmp_path / "plain.db", key="s3cret")
    forged = tmp_path / "forged.db"
    forged.write_bytes((tmp_path / "signed.db").read_bytes())
    _forge(forged, lambda m: m.__setitem__("n_frames", m["n_frames"] + 1))
    assert Memory.load(forged).n_frames_ == mem.n_frames_ + 1  # its checksum is right ...
    with pytest.raises(MapFileError, match="does not match the map key"):
        Memory.load(forged, key="s3cret")  # ... but not its signature


def test_the_key_from_the_environment_and_the_command_line(tmp_path, monkeypatch):
    mem = small_memory()
    monkeypatch.setenv(ENV, "from-env")
    mem.save(tmp_path / "m.db")
    Memory.load(tmp_path / "m.db")
    with pytest.raises(MapFileError):
        Memory.load(tmp_path / "m.db", key="nope")
    r = runner.invoke(app, ["info", str(tmp_path / "m.db")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["--key", "nope", "info", str(tmp_path / "m.db")])
    assert r.exit_code == 2 and r.output.startswith("error:") and "does not match" in r.output, r.output
    monkeypatch.delenv(ENV)
    r = runner.invoke(app, ["--key", "from-env", "info", str(tmp_path / "m.db")])
    assert r.exit_code == 0, r.output
    from topomem.io.signing import map_key

    assert map_key() is None  # --key held for that command only
