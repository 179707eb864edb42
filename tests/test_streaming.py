"""`topomem map` / `eval` stream: per-frame rows go to their files as they are made, and what a
learning pass keeps in memory does not grow with the frames (issue 11, docs/lifelong.md)."""

import csv

import numpy as np
import pytest

from topomem import Memory
from topomem.io.datasets.sources import Source
from topomem.model.frame import Frame
from topomem.eval.metrics import Featurizer, FrameSpool, Thinned, TimeStats, inference_pass, learn_pass, node_truth


def ring(n, fail_at=None):
    """A ring 4 m across, labelled; with `fail_at` the stream raises after that many frames."""
    def frames():
        for i in range(n):
            if i == fail_at:
                raise RuntimeError("the sensor died")
            a = 2 * np.pi * i / n
            p = np.array([4 * np.cos(a), 4 * np.sin(a), a + np.pi / 2])
            f = np.concatenate([np.sin(p[:2, None] * np.arange(1, 5)).ravel(), [1.0]])
            yield Frame(i, 0.2 * i, p, p.copy(), label="ring" if i % 3 else "door", features=f)

    return Source("ring", "test", n, frames)


def test_rows_are_on_disk_after_an_interrupt(tmp_path):
    mem = Memory()
    learn_pass(mem, ring(300), Featurizer())
    out = tmp_path / "frames.csv"
    with pytest.raises(RuntimeError, match="sensor died"):
        inference_pass(mem, ring(300, fail_at=77), None, Featurizer(), rows_csv=out)
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["index"]) for r in rows] == list(range(77))  # every frame given, none more
    grown = []
    with pytest.raises(RuntimeError):
        learn_pass(Memory(), ring(300, fail_at=45), Featurizer(), growth=lambda i, e, s: grown.append((i, e, s)))
    assert [g[0] for g in grown] == list(range(45)) and all(e >= 1 for _, e, _ in grown)


def test_streamed_metrics_equal_the_in_memory_ones(tmp_path):
    mem = Memory()
    learned = learn_pass(mem, ring(400), Featurizer())
    kept, rows = inference_pass(mem, ring(400), learned, Featurizer())
    streamed, none = inference_pass(mem, ring(400), learned, Featurizer(), rows_csv=tmp_path / "f.csv")
    assert none is None and len(rows) == 400
    for m in (kept, streamed):
        m.pop("timing")
    assert streamed == kept
    assert 0.5 < kept["smn"]["label_accuracy"] <= 1.0


def test_a_learning_pass_keeps_bounded_summaries():
    learned = learn_pass(Memory(), ring(600), Featurizer())
    assert learned.n_frames == 600 and len(learned.records) == 600
    # the frames come back from the spool in order, with their features, as often as asked
    idx = [r.index for r in learned.records]
    assert idx == list(range(600)) and [r.index for r in learned.records] == idx
    assert all(r.features is not None and r.image is None for r in learned.records)
    # the truth sums are per place: as many entries as places won, each the mean of its frames
    truth = node_truth(learned)
    assert sum(c for _, _, c in learned.place_truth.values()) == 600
    assert len(truth) <= 600 and all(np.hypot(*xy) < 4.01 for xy in truth.values())


def test_thinned_series_and_time_stats_stay_bounded():
    t = Thinned(cap=64)
    for i in range(10_000):
        t.add(float(i), 2.0 * i)
    at, v = t.series()
    assert len(t.values) < 64 and len(at) == len(v)
    # block means of a straight line lie on it
    assert np.allclose(v[:, 0], at) and np.allclose(v[:, 1], 2 * at)
    ms = TimeStats()
    rng = np.random.default_rng(0)
    x = rng.lognormal(0.0, 1.0, 5000)
    for v in x:
        ms.add(float(v))
    assert ms.n == 5000 and ms.mean == pytest.approx(x.mean())
    assert ms.quantile(0.5) == pytest.approx(np.median(x), rel=0.02)
    assert ms.quantile(0.99) == pytest.approx(np.percentile(x, 99), rel=0.02)


def test_spool_reads_while_it_grows():
    s = FrameSpool()
    for i in range(3):
        s.append(Frame(i, 0.0, np.zeros(3), np.zeros(3), features=np.full(4, float(i))))
    it = iter(s)
    first = next(it)
    s.append(Frame(3, 0.0, np.zeros(3), np.zeros(3)))
    assert first.index == 0 and [f.index for f in it] == [1, 2]  # a read sees the spool as it began
    assert len(s) == 4 and [f.index for f in s] == [0, 1, 2, 3]
    s.close()


def test_streamed_rows_are_the_bytes_the_kept_rows_make(tmp_path):
    mem = Memory()
    learned = learn_pass(mem, ring(200), Featurizer())
    _, rows = inference_pass(mem, ring(200), learned, Featurizer())
    inference_pass(mem, ring(200), learned, Featurizer(), rows_csv=tmp_path / "streamed.csv")
    with open(tmp_path / "kept.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)
    assert (tmp_path / "streamed.csv").read_bytes() == (tmp_path / "kept.csv").read_bytes()
