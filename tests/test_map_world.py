"""A map remembers the world it was learned in; eval of a sim: source takes it unless told."""

import numpy as np
import pytest

from topomem.cli.runs import map_world as _map_world, world_of as _world_of
from topomem.memory import Memory
from topomem.io.store import MapFileError


def small_memory():
    mem = Memory(seed=0)
    rng = np.random.default_rng(0)
    for i in range(30):
        mem.observe(rng.normal(size=16), [0.1 * i, 0.0], heading=0.0, label="a" if i < 15 else "b")
    return mem


def test_world_saved_and_loaded(tmp_path):
    mem = small_memory()
    mem.world_ = _world_of("sim:office:laps=2", "sim", 7)
    assert mem.world_ == {"source": "sim:office:laps=2", "kind": "sim", "world": "office", "world_seed": 7}
    mem.save(tmp_path / "m.db")
    back = Memory.load(tmp_path / "m.db")
    assert back.world_ == mem.world_
    # a map saved without it (the library's default) loads with None
    plain = small_memory()
    plain.save(tmp_path / "p.db")
    assert Memory.load(tmp_path / "p.db").world_ is None


def test_map_world_choice():
    mem = small_memory()
    mem.world_ = _world_of("sim:office", "sim", 0)
    spec, note = _map_world("sim:office:laps=3", mem)
    assert spec == "sim:office:laps=3:seed=0" and "map's world (office seed 0)" in note
    assert _map_world("sim:office:seed=4", mem) == ("sim:office:seed=4", None)  # told otherwise
    assert _map_world("sim:building", mem) == ("sim:building", None)  # another world: as given
    mem.world_ = _world_of("sim:building:seed=12", "sim", 0)
    assert _map_world("sim:building", mem)[0] == "sim:building:seed=12"
    mem.world_ = None
    assert _map_world("sim:office", mem) == ("sim:office", None)


def test_bad_world_meta_is_refused(tmp_path):
    mem = small_memory()
    mem.world_ = {"source": ["not", "a", "string"]}
    mem.save(tmp_path / "m.db")
    with pytest.raises(MapFileError, match="world"):
        Memory.load(tmp_path / "m.db")
