"""The Incremental Recurrent Kernel Machine: one growing layer of topomem (SPEC section 1).

State lives in preallocated arrays indexed by *slot* that grow by doubling. A node keeps its
public id for life; a pruned node's slot is reused by a later node under a new id, so no id a user
holds is ever renumbered. Per step the work is one pass over the live slots plus O(degree)
bookkeeping around the winner. The edges live in arrays too (`nbr_`, `age_`, `deg_`; `edges_` reads
them as {slot: {neighbour: age}}).

Two engines run the step. "numba" and "numba32" (the default when numba imports) run the whole
step in one compiled call (`engine.learn.learn_step`: the fused pass for distances, kernel
recursion, winner and second, then edges, insertion, Eq. 9-10 and the label counts; the GWR edges
are arrays, `engine.edges`), and Python keeps only the ids and the free slots; the temporal counts
live in arrays too (`trans_`, `engine.rows.Pairs`; `next_` reads them as {m: {n: count}}), counted
by the compiled frame (`engine.frame`) or by `rows.count` after a step; "numba32" reads the feature
columns from a float32 copy. "numpy" is the reference: the same equations as NumPy array
operations (one BLAS matrix-vector product per step, `model.reference`). Choose with the `engine`
argument or the TOPOMEM_ENGINE environment variable. The compiled engines write K = 0 where
T >= 40 (K < 2^-57 changes no later energy, `kernels.BOUND_T`), and numba32 skips the blocks of
slots whose positions put them there (the position bound, `engine.scan`; bit for bit the pass over
all slots).

The class is put together from mixins, one module each: `LayerViews` (read-only views),
`ReferenceStep` (the NumPy step), `LayerState` (checks, get_state / set_state) and
`CompiledLayer` (the compiled engine's arguments, its step's Python side, array growth).
"""

from __future__ import annotations

import heapq
import os
from collections.abc import Mapping

import numpy as np

from topomem.engine import edges as _edges
from topomem.engine import rows as _rows
from topomem.engine import vcounts as _vcounts
from topomem.engine import threads
from topomem.model.compiledlayer import (CompiledLayer, StepResult, box_rows, doubled, empty_boxes, kernels,  # noqa: F401
                                         load_kernels)
from topomem.model.reference import ReferenceStep
from topomem.model.layerstate import LayerState
from topomem.model.layerviews import LayerViews
from topomem.params import LayerParams

_INITIAL_CAPACITY = 64
INITIAL_DEGREE = 8  # entries per row of the edge arrays; doubles when a row fills

ENGINES = ("numba32", "numba", "numpy")
def default_engine() -> str:
    """TOPOMEM_ENGINE if set, else numba32 when numba imports, else numpy."""
    name = os.environ.get("TOPOMEM_ENGINE", "").strip().lower()
    if name:
        if name not in ENGINES:
            raise ValueError(f"TOPOMEM_ENGINE must be one of {ENGINES}, got {name!r}")
        return name
    return "numba32" if load_kernels() else "numpy"


class EdgeView(Mapping):
    """The layer's edges read as {slot: {neighbour slot: age}} over its edge arrays, live slots
    only. Read-only: a row is a fresh dict; change edges with `IRKM.connect` / `disconnect`."""

    __slots__ = ("_layer",)

    def __init__(self, layer: "IRKM"):
        self._layer = layer

    def __getitem__(self, slot) -> dict[int, int]:
        layer = self._layer
        a = int(slot)
        if not (0 <= a < layer.high_ and layer.alive_[a]):
            raise KeyError(slot)
        d = int(layer.deg_[a])
        return dict(zip(layer.nbr_[a, :d].tolist(), layer.age_[a, :d].tolist()))

    def __contains__(self, slot) -> bool:
        try:
            a = int(slot)
        except (TypeError, ValueError):
            return False
        layer = self._layer
        return 0 <= a < layer.high_ and bool(layer.alive_[a])

    def __iter__(self):
        return iter(self._layer.live_slots().tolist())

    def __len__(self) -> int:
        return self._layer.n_nodes


class IRKM(LayerViews, ReferenceStep, LayerState, CompiledLayer):
    """A growing recursive-kernel network over inputs of dimension `dim`.

    `context_dims` leading input dimensions carry the Gamma context (0 disables it). `low_dims`
    leading input dimensions (and their context copies) are bounded in magnitude, as unit-norm
    features are: the numba32 engine keeps them in float32; the rest stay in float64.

    `bounds` = (position_bound, replay_row_test): numba32 skips the blocks of slots that the
    position bound proves have K = 0, and (with the class's `row_test`) bounds the rows of
    replayed inputs as those of live ones; bit-exact, False computes every slot (for the tests
    that compare the two).
    """

    # ... the live pass also bounds each row of a block its box keeps by its own position
    # (`kernels.scan`'s row_test; bit-exact): where slots are reused in any order, so that a block
    # of four holds nodes far apart (the semantic layer's); read when the step parameters are built
    row_test = False

    def __init__(self, params: LayerParams, dim: int, context_dims: int, n_labels: int = 0,
                 low_dims: int = 0, engine: str | None = None, bounds: tuple[bool, bool] = (True, True)):
        params.validate()
        if dim < 1 or not (0 <= context_dims <= dim) or not (0 <= low_dims <= dim):
            raise ValueError(f"bad layer shape: dim={dim}, context_dims={context_dims}, low_dims={low_dims}")
        engine = default_engine() if engine is None else engine
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
        if engine != "numpy" and not load_kernels():
            raise ValueError(f"engine {engine!r} needs numba, which does not import here; use 'numpy'")
        self.engine = engine
        self.threads = 1  # BLAS threads of the NumPy engine (the compiled ones call no BLAS)
        self.params = params
        self.dim = int(dim)
        self.context_dims = int(context_dims)
        cap = _INITIAL_CAPACITY
        width = self.dim + self.context_dims
        # Weight and context side by side so that one product gives both distances.
        self.state_ = np.zeros((cap, width))
        # alpha1 |w|^2 + alpha2 |c|^2 per slot; inf on free slots, so that their distance is inf
        # without a mask in the per-step pass
        self.sqnorm_ = np.full(cap, np.inf)
        self.kernel_ = np.zeros(cap)  # carried K_j(t-1)
        self.regularity_ = np.ones(cap)
        self.alive_ = np.zeros(cap, dtype=bool)
        self.ids_ = np.full(cap, -1, dtype=np.int64)
        # a node just inserted for a live input unlike every node holds the slot that won before it
        # (>= 0) until the next live input decides: -2 a glitch (the input went straight back to
        # that slot's neighbourhood), -1 a place (and every node that needs no such test)
        self.pending_ = np.full(cap, -1, dtype=np.int64)
        # V[j, l], sparse: each node's nonzero counts (`_vcounts`; `labels_` reads it as the dense V)
        self.vcounts_ = _vcounts.empty(cap)
        self._n_label_cols = max(n_labels, 4)  # the columns of V (grown by doubling as labels appear)
        self._labels_view = _vcounts.DenseView(self)
        self._norm_weights = np.concatenate((np.full(self.dim, params.alpha1), np.full(self.context_dims, params.alpha2)))
        self._c_input = 1.0 / (2.0 * params.sigma_i2)
        self._c_recursion = 1.0 / params.sigma2
        # GWR edges (see _edges): row a lists a's neighbours (nbr_) and the edges' ages (age_)
        self.nbr_ = np.full((cap, INITIAL_DEGREE), -1, dtype=np.int64)
        self.age_ = np.zeros((cap, INITIAL_DEGREE), dtype=np.int64)
        self.deg_ = np.zeros(cap, dtype=np.int64)
        self._edge_view = EdgeView(self)
        # the temporal counts P[m, n] (Eq. 12) as arrays (`_rows`; `next_` reads them as
        # {m: {n: count}}), with Eq. 13's argmax of each row kept as P changes (`succ_slots_`)
        self.trans_ = _rows.Pairs(cap, 1, best=True)
        self.id_to_slot_: dict[int, int] = {}
        self.free_: list[int] = []  # heap of reusable slots
        self.high_ = 0  # slots [0, high_) have ever been used
        self.next_id_ = 0
        self.prev_winner_ = -1  # slot that won the previous step (-1: none, context is 0)
        # the inputs learned (n_seen_: the first two become nodes), then the slots the compiled
        # passes computed, for live inputs and replayed ones, and the slots they covered (computed
        # or skipped by the position bound), live and replayed (diagnostics, not saved): counted
        # by the compiled step itself
        self._counts = np.zeros(5, dtype=np.int64)
        # compiled engines: which columns go through the expansion (low) and which are summed
        # as differences in float64 (high); numba32 mirrors the low columns in float32
        self._compiled = engine != "numpy"
        self._mirror = engine == "numba32"
        if self._mirror:
            low = [k for k in range(low_dims)] + [self.dim + k for k in range(min(low_dims, self.context_dims))]
        else:
            low = list(range(width))
        self._low_cols = np.array(low, dtype=np.int64)
        self._hi_cols = np.array([k for k in range(width) if k not in set(low)], dtype=np.int64)
        self.low_ = np.zeros((cap, len(low) if self._mirror else 0), dtype=np.float32)
        self.lown_ = np.zeros(cap)
        self.hi_ = np.zeros((cap, self._hi_cols.size))
        self._q = np.zeros(width)  # [x ; C(t)] of the last compiled step
        self._qlow = np.zeros(len(low), dtype=np.float32 if self._mirror else np.float64)
        self._zero = np.float32(0.0) if self._mirror else 0.0
        self._scratch = np.zeros(cap)  # per-slot dot products of the compiled pass
        # the position bound (numba32, whose high columns are the positions): per block of four
        # slots the box of their high columns, min then max (empty: min > max); the pass skips a
        # block whose box puts every node where K is written 0 (T >= _kernels.BOUND_T)
        self._bound = self._mirror and self._hi_cols.size > 0 and bool(bounds[0])
        self._replay_rows = bool(bounds[1])
        self.box_ = empty_boxes(cap, self._hi_cols.size)
        self._tarr = np.zeros(cap)  # per-slot energies of the bounded pass
        self._skip = np.zeros(cap // 4, dtype=bool)
        # per group of 64 slots: whether a K != 0 may be there (False: every K of the group is 0,
        # and the bounded pass that skips the group need not write them 0 again)
        self._kdirty = np.ones((cap + 63) // 64, dtype=bool)
        self._pf, self._pf_for = None, None  # the compiled step's float parameters, and for which params
        self._args = None  # kernel_args, kept until an array is replaced (_ensure_capacity and the like)
        self._ref, self._ref_for = None, None  # kernel_ref, and the kernel_args tuple it holds


    def replace_vcounts(self, v: np.ndarray) -> None:
        """Put a new array of sparse label counts in place (a wider one, or loaded)."""
        self.vcounts_ = v
        self._args = None


    def ensure_label_columns(self, n: int) -> None:
        """Columns of V for n labels (doubling); the sparse counts need no room for them."""
        if n > self._n_label_cols:
            self._n_label_cols = doubled(self._n_label_cols, n)

    def _sqnorms(self, rows: np.ndarray) -> np.ndarray:
        """alpha1 |w|^2 + alpha2 |c|^2 per row, each row summed on its own (a matrix-vector
        product may round a row differently depending on the rows beside it, and then a loaded map
        would not continue bit for bit as the saved one)."""
        return (rows * rows * self._norm_weights).sum(axis=-1)

    def refresh_norm(self, slots) -> None:
        if self._compiled:
            slots = np.atleast_1d(np.asarray(slots, dtype=np.int64))
            kernels().refresh(self.state_, slots, self._norm_weights, self._low_cols, self._hi_cols, self.sqnorm_,
                             self._mirror, self.low_, self.lown_, self.hi_, self.alive_, self.box_)
            return
        self.sqnorm_[slots] = self._sqnorms(self.state_[slots])

    def new_node(self, weight: np.ndarray, context: np.ndarray, kernel: float, anchor: int = -1) -> int:
        if self.free_:
            slot = heapq.heappop(self.free_)
        else:
            slot = self.high_
            self.ensure_capacity(slot + 1)
            self.high_ += 1
        self.state_[slot, : self.dim] = weight
        self.state_[slot, self.dim :] = context
        self.refresh_norm(slot)
        self.kernel_[slot] = kernel
        self.kernel_written(slot)
        self.regularity_[slot] = 1.0
        self.alive_[slot] = True
        _vcounts.clear(self.vcounts_, slot)
        self.ids_[slot] = self.next_id_
        self.pending_[slot] = anchor
        self.id_to_slot_[self.next_id_] = slot
        self.next_id_ += 1
        self.deg_[slot] = 0
        return slot

    # ----------------------------------------------------------------- edges
    def connect(self, a: int, b: int) -> None:
        """Create the edge a-b, or reset its age to 0."""
        if a == b or not (self.alive_[a] and self.alive_[b]):
            raise ValueError(f"an edge needs two different live slots, got {a} and {b}")
        self._keep_room(a, b)
        _edges.connect(self.nbr_, self.age_, self.deg_, a, b)
        self._keep_room(a, b)  # a compiled step may add one more

    def disconnect(self, a: int, b: int) -> None:
        _edges.disconnect(self.nbr_, self.age_, self.deg_, a, b)

    def age_edges(self, slot: int) -> bool:
        """Age the node's edges by one; True if one is now older than a_max."""
        return _edges.age_row(self.nbr_, self.age_, self.deg_, slot, self.params.a_max)

    def _drop_old_edges(self, slot: int) -> None:
        _edges.drop_old(self.nbr_, self.age_, self.deg_, slot, self.params.a_max)

    # ----------------------------------------------------------------- the step
    def global_context(self) -> np.ndarray:
        """C(t) = beta w_b(t-1) + (1 - beta) c_b(t-1), over the context dims; 0 at the start."""
        b = self.prev_winner_
        if b < 0 or self.context_dims == 0:
            return np.zeros(self.context_dims)
        beta = self.params.beta
        return beta * self.state_[b, : self.context_dims] + (1.0 - beta) * self.state_[b, self.dim :]

    def reset_context(self) -> None:
        """Fresh recurrent state: C = 0 and every K = 1 (SPEC 5, inference from a fresh start)."""
        self.prev_winner_ = -1
        self.kernel_[: self.high_] = np.where(self.alive_[: self.high_], 1.0, 0.0)
        self.kernel_written()


    def check_input(self, x, label: int = -1) -> None:
        """Raise ValueError, before anything changes, unless x is a finite real vector of length
        `dim` and label a V column (-1 for none)."""
        if not isinstance(x, np.ndarray) or x.shape != (self.dim,) or x.dtype.kind != "f":
            shape = getattr(x, "shape", None)
            raise ValueError(f"layer input must be a float array of shape ({self.dim},), got {type(x).__name__} {shape}")
        if not np.isfinite(x).all():
            raise ValueError("layer input contains NaN or inf")
        if isinstance(label, bool) or not isinstance(label, (int, np.integer)) or not -1 <= label < self._n_label_cols:
            raise ValueError(f"label must be -1 or a column of V in [0, {self._n_label_cols}), got {label!r}")

    def may_insert(self, best: int, label: int) -> bool:
        """Extra insertion gate; the semantic layer adds its label test here."""
        return True

    def label_inserts(self, best: int, label: int, activity: float) -> bool:
        """A second reason to insert, beside low activity; the episodic layer's label test."""
        return False

    def rate_factor(self, best: int, label: int) -> float:
        """Extra factor on the learning rates; the semantic layer's psi (Eq. 16)."""
        return 1.0

    def step(
        self,
        x: np.ndarray,
        label: int = -1,
        learn: bool = True,
        insert: bool = True,
        temporal: bool = True,
    ) -> StepResult:
        """One input through the layer. `label` is a column index of V or -1 for none.
        `temporal=False` marks a replayed input: no temporal count, and it confirms no node."""
        self.check_input(x, label)
        return self.step_checked(x, label, learn, insert, temporal)

    def step_checked(self, x: np.ndarray, label: int = -1, learn: bool = True, insert: bool = True,
                     temporal: bool = True) -> StepResult:
        """`step` for an input already known to be valid: a finite float vector of length `dim`
        that the memory made itself (a checked frame's encoding, a node's own weight; a view of
        another layer's state is fine, it is read before anything is written) and a V column."""
        if not self._compiled:
            with threads.limit(self.threads):
                return self._step(x, label, learn, insert, temporal)
        return self._step(x, label, learn, insert, temporal)

    # the semantic layer's insertion gate and psi (may_insert / rate_factor) in the compiled step
    _semantic = False
    # the episodic layer's label test (label_inserts) in the compiled step
    _label_test = False


    def _judge_glitch(self, best: int, second: int) -> None:
        """The live input after a node inserted for an unlike input: if it is won by the node that
        won before that insertion, or a neighbour of it, while the new node is neither winner nor
        runner-up, the robot never left: the new node was a one-frame glitch (pruned)."""
        new = self.prev_winner_
        if new < 0 or self.pending_[new] < 0:
            return
        anchor = int(self.pending_[new])
        back = best == anchor or _edges.has(self.nbr_, self.deg_, anchor, best)
        self.pending_[new] = -2 if back and new not in (best, second) else -1


    def _count_label(self, slot: int, label: int) -> None:
        """Eq. 19-21: reward the input's label, penalise the others, clamp at 0 (`_vcounts.count`)."""
        p = self.params
        _vcounts.count(self.vcounts_, slot, label, p.phi_plus, p.phi_minus)
        if _vcounts.full(self.vcounts_, slot):
            self.widen()

    def count_transition(self, prev: int, cur: int) -> None:
        """Eq. 12's count of prev -> cur and its row's kept argmax (`_rows.count`)."""
        t = self.trans_
        if _rows.count(*t.fields(), prev, cur):
            t.keep_room()

    def take_transitions(self, old: int, new: int, skip=()) -> None:
        """Move the temporal counts of slot `old` to slot `new` (m -> old becomes m -> new, old -> n
        becomes new -> n, added to what `new` has), before `old` is removed; counts between the
        two and to the slots in `skip` go; the kept successors (Eq. 13) of the rows touched are
        taken again. O(transitions of old)."""
        skip = set(skip) | {old, new}
        t = self.trans_
        for n in t.targets(old):
            c = t.pop(old, n)
            if n not in skip:
                t.add(new, n, c)
        for m in t.sources(old):
            c = t.pop(m, old)
            if m not in skip:
                t.add(m, new, c)

    def successor(self, slot: int) -> int:
        """Eq. 13: argmax_n P[slot, n] (the lowest slot on ties), or -1 for an empty row."""
        best = self.trans_.best
        return int(best[slot]) if 0 <= slot < best.size else -1

    # ----------------------------------------------------------------- removal
    def prune(self) -> list[int]:
        """Eq. 11: remove nodes with no edge whose regularity exceeds mean + std; and (a
        departure, docs/model-choices.md) one-frame glitches: nodes inserted for a live input of
        activity below `glitch_activity` after which the very next live input went back to where
        the robot was (see `_judge_glitch`). Returns the removed ids."""
        if self._compiled:  # one compiled pass where no live node lacks an edge (nearly every batch)
            lone, glitches = kernels().prune_scan(self.alive_, self.deg_, self.pending_, self.high_)
            if not lone:
                return [self.remove(s) for s in (glitches.tolist() if self.params.prune_glitches else ())]
        live = self.live_slots()
        doomed = set()
        lone = live[self.deg_[live] == 0]
        if live.size >= 3 and lone.size:  # (no node without an edge: the statistics decide nothing)
            r = self.regularity_[live]
            threshold = r.mean() + r.std()
            doomed = {int(s) for s in lone[self.regularity_[lone] > threshold]}
        if self.params.prune_glitches:
            doomed |= set(live[self.pending_[live] == -2].tolist())
        return [self.remove(s) for s in sorted(doomed)]

    def remove(self, slot: int) -> int:
        """Remove one node and every reference to it. Returns its id."""
        for n in self.neighbours(slot).tolist():
            self.disconnect(slot, n)
        t = self.trans_
        for n in t.targets(slot):
            t.pop(slot, n)
        for m in t.sources(slot):
            t.pop(m, slot)
        node_id = int(self.ids_[slot])
        del self.id_to_slot_[node_id]
        self.ids_[slot] = -1
        self.pending_[slot] = -1
        self.pending_[self.pending_ == slot] = -1  # a node waiting on this one as its anchor
        self.alive_[slot] = False
        self.kernel_[slot] = 0.0
        _vcounts.clear(self.vcounts_, slot)
        self.state_[slot] = 0.0
        self.sqnorm_[slot] = np.inf
        self.regularity_[slot] = 1.0
        if self._bound:
            kernels().box_block(self.hi_, self.alive_, slot >> 2, -1, self.box_)
        heapq.heappush(self.free_, slot)
        if self.prev_winner_ == slot:
            self.prev_winner_ = -1
        self.on_remove(slot)
        return node_id

    def on_remove(self, slot: int) -> None:
        """Hook for a layer's own per-node structures."""

