"""One contract, every learner: like scikit-learn's common estimator checks, the same checks run
against each layer class (IRKM, EpisodicLayer, SemanticLayer) and against Memory.

The contract: after a random stream the index structures agree and the run is deterministic; the
state round-trips exactly and continuing the copy equals continuing the original; node ids are
stable (never renumbered, never reused); regularity stays in [1 - 1/lam, 1]; bad input is refused
with ValueError and changes nothing.
"""

import math

import numpy as np
import pytest

from topomem import Memory, MemoryParams
from topomem.io import store
from topomem.model.episodic import EpisodicLayer
from topomem.model.irkm import IRKM
from topomem.params import LayerParams
from topomem.model.semantic import SemanticLayer

# defaults that let a short random stream grow, habituate and prune
LAYER = LayerParams(rho_a=0.7, rho_r=0.3, tau_b=0.9, sigma2=5.0, context="features", a_max=20)


class LayerCase:
    """Adapter: a bare layer fed random inputs with labels among three."""

    def __init__(self, cls):
        self.cls = cls
        self.name = cls.__name__

    def make(self):
        if self.cls is EpisodicLayer:
            layer = EpisodicLayer(LAYER, n_features=4, position_scale_m=0.2)
        else:
            layer = self.cls(LAYER, 6, 4)
        layer.ensure_label_columns(3)
        return layer

    def stream(self, rng, n):
        walk = np.cumsum(rng.normal(0, 0.3, (n, 6)), axis=0)
        return [(w, int(rng.integers(-1, 3))) for w in walk]

    def feed(self, obj, items):
        for k, (x, z) in enumerate(items):
            prev = obj.prev_winner_
            res = obj.step(x, z)
            if isinstance(obj, EpisodicLayer):
                obj.record_motion(prev, res.winner, x[4], x[5], 0.1 * k, 0.2 * k)
            if k % 10 == 9:
                obj.prune()

    def layers(self, obj):
        return [obj]

    def state(self, obj):
        arrays, meta = obj.get_state()
        return {k: v.tobytes() + str(v.shape).encode() for k, v in arrays.items()}, sorted(meta.items())

    def round_trip(self, obj, tmp_path):
        copy = self.make()
        arrays, meta = obj.get_state()
        copy.set_state({k: v.copy() for k, v in arrays.items()}, dict(meta))
        return copy

    def bad_inputs(self, obj):
        good = np.zeros(6)
        return [
            (lambda: obj.step(np.zeros(5)), "shape"),
            (lambda: obj.step(np.zeros((2, 3))), "shape"),
            (lambda: obj.step([0.0] * 6), "float array"),
            (lambda: obj.step(np.arange(6)), "float array"),  # integers
            (lambda: obj.step(np.full(6, np.nan)), "NaN"),
            (lambda: obj.step(np.array([0, 0, 0, 0, 0, np.inf])), "NaN or inf"),
            (lambda: obj.step(good, obj.n_label_columns), "column of V"),
            (lambda: obj.step(good, -2), "column of V"),
            (lambda: obj.step(good, 1.0), "column of V"),
            (lambda: obj.step(np.zeros(6, complex)), "float array"),
        ]


class MemoryCase:
    """Adapter: a Memory fed frames of random features along a random walk."""

    name = "Memory"

    def make(self):
        return Memory(MemoryParams(batch_size=7, episodic=LAYER, semantic=LAYER), seed=4)

    def stream(self, rng, n):
        walk = np.cumsum(rng.normal(0, 0.1, (n, 2)), axis=0)
        feats = rng.normal(size=(n, 5)) + walk[:, :1]
        labels = [None if z < 0 else "abc"[z] for z in rng.integers(-1, 3, n)]
        return list(zip(feats, walk, labels))

    def feed(self, obj, items):
        t0 = 0.0 if obj.last_time_ is None else obj.last_time_ + 0.2
        for k, (f, p, z) in enumerate(items):
            obj.observe(f, p, label=z, time=t0 + 0.2 * k)

    def layers(self, obj):
        return [obj.episodic, obj.semantic]

    def state(self, obj):
        meta, arrays = store.map_state(obj)
        return {k: v.tobytes() + str(v.shape).encode() for k, v in arrays.items()}, repr(sorted(meta.items()))

    def round_trip(self, obj, tmp_path):
        obj.save(tmp_path / "contract.db")
        return Memory.load(tmp_path / "contract.db")

    def bad_inputs(self, obj):
        ok = dict(features=np.ones(5), position=(0.0, 0.0))
        return [
            (lambda: obj.observe(np.ones(4), (0.0, 0.0)), "length 4"),
            (lambda: obj.observe(np.array([1, np.nan, 0, 0, 0]), (0.0, 0.0)), "NaN"),
            (lambda: obj.observe(np.ones(5, complex), (0.0, 0.0)), "complex"),
            (lambda: obj.observe(position=(1e9, 0.0), features=ok["features"]), "from the origin"),
            (lambda: obj.observe(**ok, label="bad\udc80"), "surrogate"),
            (lambda: obj.observe(**ok, label=7), "label must be a string"),
            (lambda: obj.observe(**ok, heading=float("inf")), "heading"),
            (lambda: obj.observe(**ok, time=-1.0), "time runs backwards"),
            (lambda: obj.localize(np.ones(5), (0.0, float("nan"))), "NaN"),
        ]


CASES = [LayerCase(IRKM), LayerCase(EpisodicLayer), LayerCase(SemanticLayer), MemoryCase()]


@pytest.fixture(params=CASES, ids=lambda c: c.name)
def case(request):
    return request.param


def fed(case, seed=0, n=120):
    obj = case.make()
    case.feed(obj, case.stream(np.random.default_rng(seed), n))
    return obj


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_consistent_and_deterministic_after_a_random_stream(case, seed):
    a, b = fed(case, seed), fed(case, seed)
    for layer in case.layers(a):
        layer.check_consistency()
        assert layer.n_nodes >= 2
    assert case.state(a) == case.state(b)
    assert case.state(a) != case.state(fed(case, seed + 10))  # the stream matters


def test_state_round_trips_and_continues_identically(case, tmp_path):
    a = fed(case)
    b = case.round_trip(a, tmp_path)
    assert case.state(b) == case.state(a)
    more = case.stream(np.random.default_rng(99), 60)
    case.feed(a, more)
    case.feed(b, more)
    assert case.state(b) == case.state(a)


def test_ids_are_stable_and_never_reused(case):
    obj = case.make()
    rng = np.random.default_rng(5)
    n_layers = len(case.layers(case.make())) if not isinstance(case, MemoryCase) else 2
    seen: list[dict[int, int]] = [dict() for _ in range(n_layers)]
    ever: list[set[int]] = [set() for _ in range(n_layers)]
    for _ in range(8):
        case.feed(obj, case.stream(rng, 30))
        for k, layer in enumerate(case.layers(obj)):
            now = dict(layer.id_to_slot_)
            for i, slot in seen[k].items():
                if i in now:
                    assert now[i] == slot, f"id {i} moved from slot {slot} to {now[i]}"
                    assert layer.ids_[slot] == i
            born = set(now) - set(seen[k])
            assert not born & ever[k], "a removed id came back"
            assert all(i > max(ever[k], default=-1) for i in born), "new ids must be fresh"
            ever[k] |= set(now)
            seen[k] = now
    assert all(ever), "the stream built no node"


def test_regularity_stays_in_its_bounds(case):
    obj = fed(case, n=200)
    for layer in case.layers(obj):
        lo = 1.0 - 1.0 / layer.params.lam
        r = layer.regularity_[layer.live_slots()]
        assert r.size and np.all(r >= lo - 1e-12) and np.all(r <= 1.0)
        assert r.min() < 0.5  # the stream habituated some node: the bound is not met trivially


def test_bad_input_is_refused_and_changes_nothing(case):
    obj = fed(case)
    before = case.state(obj)
    carried = [(layer.kernel_.copy(), layer.prev_winner_) for layer in case.layers(obj)]
    for call, message in case.bad_inputs(obj):
        with pytest.raises(ValueError, match=message):
            call()
        assert case.state(obj) == before, message
        for layer, (k, pw) in zip(case.layers(obj), carried):
            assert np.array_equal(layer.kernel_, k) and layer.prev_winner_ == pw, message


def test_pruning_keeps_the_contract(case):
    # an isolated never-fired node in a trained layer goes at the next prune, and the rest holds
    obj = fed(case, n=200)
    layer = case.layers(obj)[0]
    w = layer.weights_[layer.live_slots()[0]] + 100.0
    ghost = layer.new_node(w, np.zeros(layer.context_dims), 0.0)
    gid = int(layer.ids_[ghost])
    r = layer.regularity_[layer.live_slots()]
    assert r.mean() + r.std() < 1.0
    ids_before = dict(layer.id_to_slot_)
    removed = layer.prune()
    assert gid in removed
    for i, s in ids_before.items():
        if i not in removed:
            assert layer.id_to_slot_[i] == s
    layer.check_consistency()
    assert math.isfinite(float(layer.regularity_[layer.live_slots()].sum()))
