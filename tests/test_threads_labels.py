"""A memory shared by threads (observe in one, save in another) and a bound on distinct labels."""

import math
import threading

import numpy as np
import pytest

from topomem import Memory, MemoryParams

from test_store import state_of


def frame(i):
    a = 2 * math.pi * i / 40
    p = (3 * math.cos(a), 3 * math.sin(a))
    f = np.array([math.sin(p[0]), math.cos(p[1]), math.sin(2 * p[0]), 1.0])
    return f, p, a, "north" if p[1] > 0 else "south"


def feed(mem, lo, hi, out):
    for i in range(lo, hi):
        f, p, h, z = frame(i)
        e = mem.observe(f, p, heading=h, label=z, time=0.2 * i)
        out.append((e.episodic_node, e.semantic_node, e.label))


def test_save_in_one_thread_while_another_observes(tmp_path):
    """Saves race a thread that observes: every saved file loads whole, and the observing thread
    gets what an unshared memory gets."""
    alone = []
    feed(Memory(seed=1), 0, 400, alone)
    mem, got, errors, saved = Memory(seed=1), [], [], []
    feed(mem, 0, 5, got)
    done = threading.Event()

    def saver():
        k = 0
        while not done.is_set():
            try:
                path = tmp_path / f"s{k % 3}.db"
                mem.save(path)
                Memory.load(path).check_consistency()
                saved.append(k)
            except Exception as e:  # noqa: BLE001 - any failure is the finding
                errors.append(repr(e))
            k += 1

    t = threading.Thread(target=saver)
    t.start()
    try:
        feed(mem, 5, 400, got)
    finally:
        done.set()
        t.join()
    assert errors == [] and len(saved) >= 1
    assert got == alone


@pytest.mark.parametrize("call", ["observe", "save", "localize"])
def test_a_held_memory_lock_keeps_other_threads_out(tmp_path, call):
    mem = Memory(seed=1)
    feed(mem, 0, 20, [])
    f, p, h, z = frame(20)
    calls = {"observe": lambda: mem.observe(f, p, heading=h, label=z, time=4.0),
             "save": lambda: mem.save(tmp_path / "m.db"),
             "localize": lambda: mem.localize(f, p, heading=h)}
    finished = threading.Event()
    t = threading.Thread(target=lambda: (calls[call](), finished.set()))
    with mem.locked():
        before = state_of(mem)
        t.start()
        finished.wait(0.5)  # (a slow machine can only make this pass wrongly, never fail wrongly)
        assert not finished.is_set(), f"{call} ran while another thread held the memory"
        assert state_of(mem) == before
    t.join()
    assert finished.is_set()


def test_labels_beyond_max_labels_are_refused_and_change_nothing():
    mem = Memory(MemoryParams(max_labels=3), seed=0)
    f, p, h, _ = frame(0)
    for i, z in enumerate(["a", "b", "c"]):
        mem.observe(f, (p[0] + 0.1 * i, p[1]), heading=h, label=z, time=0.2 * i)
    before = state_of(mem)
    with pytest.raises(ValueError, match="max_labels"):
        mem.observe(f, p, heading=h, label="d", time=1.0)
    assert state_of(mem) == before
    mem.observe(f, p, heading=h, label="a", time=1.0)  # a known label, and none, still go in
    mem.observe(f, p, heading=h, label=None, time=1.2)
    assert mem.label_names() == ["a", "b", "c"]


def test_the_default_label_bound_stops_a_stream_with_an_id_in_its_label():
    mem = Memory(seed=0)
    f, p, h, _ = frame(0)
    with pytest.raises(ValueError, match="max_labels"):
        for i in range(MemoryParams().max_labels + 1):
            mem.observe(f, p, heading=h, label=f"frame {i}", time=0.2 * i)
    assert len(mem.label_names()) == MemoryParams().max_labels == 1000
