"""The Incremental Recurrent Kernel Machine: one growing layer of topomem (SPEC section 1).

State lives in preallocated arrays indexed by *slot* that grow by doubling. A node keeps its
public id for life; a pruned node's slot is reused by a later node under a new id, so no id a user
holds is ever renumbered. Per step the work is one pass over the live slots plus O(degree)
bookkeeping around the winner. The edges live in arrays too (`nbr_`, `age_`, `deg_`; `edges_` reads
them as {slot: {neighbour: age}}).

Two engines run the step. "numba" and "numba32" (the default when numba imports) run the whole
step in one compiled call (`_kernels.learn_step`: the fused pass for distances, kernel recursion,
winner and second, then edges, insertion, Eq. 9-10 and the label counts; the GWR edges are arrays,
`_edges`), and Python keeps only the ids and the free slots; the temporal counts live in arrays too
(`trans_`, `_rows.Pairs`; `next_` reads them as {m: {n: count}}), counted by the compiled frame
(`_kernels.frame`) or by `_rows.count` after a step; "numba32" reads
the feature columns from a float32 copy. "numpy" is the
reference: the same equations as NumPy array operations (one BLAS matrix-vector product per step).
Choose with the `engine` argument or the TOPOMEM_ENGINE environment variable. The compiled
engines write K = 0 where T >= 40 (K < 2^-57 changes no later energy, `_kernels.BOUND_T`), and
numba32 skips the blocks of slots whose positions put them there (the position bound,
`_kernels.scan`; bit for bit the pass over all slots).
"""

from __future__ import annotations

import heapq
import os
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from topomem.engine import edges as _edges
from topomem.engine import rows as _rows
from topomem.engine import vcounts as _vcounts
from topomem.engine import threads
from topomem.engine import BOX_GROUP
from topomem.params import LayerParams

_INITIAL_CAPACITY = 64
_INITIAL_DEGREE = 8  # entries per row of the edge arrays; doubles when a row fills

ENGINES = ("numba32", "numba", "numpy")
_kernels = None  # the compiled kernels, imported with numba when a compiled layer is first built


def _load_kernels() -> bool:
    """Import the compiled kernels (numba) once; False if numba is missing or broken."""
    global _kernels
    if _kernels is None:
        try:
            from topomem.engine import kernels as k
        except ImportError:  # the reference engine still works
            return False
        _kernels = k
    return True


def default_engine() -> str:
    """TOPOMEM_ENGINE if set, else numba32 when numba imports, else numpy."""
    name = os.environ.get("TOPOMEM_ENGINE", "").strip().lower()
    if name:
        if name not in ENGINES:
            raise ValueError(f"TOPOMEM_ENGINE must be one of {ENGINES}, got {name!r}")
        return name
    return "numba32" if _load_kernels() else "numpy"


@dataclass(slots=True)
class StepResult:
    """What one step of a layer decided. Slots are internal; ids are public."""

    winner: int  # slot of the node that represents this input (the new node after an insertion)
    best: int  # slot of the best-matching node before any insertion
    second: int  # slot of the second best (-1 if the layer has one node)
    activity: float  # a_b = K_b in (0, 1]
    inserted: bool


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


def _doubled(size: int, n: int) -> int:
    """size doubled until it holds n."""
    while size < n:
        size *= 2
    return size


# The box array holds a row per block of four slots (capacity // 4), then a row per group of
# BOX_GROUP blocks, whose box the compiled pass tests first.


def box_rows(capacity: int) -> int:
    """Rows of the box array for `capacity` slots: one per block of four, then one per group."""
    blocks = capacity // 4
    return blocks + (blocks + BOX_GROUP - 1) // BOX_GROUP


def _empty_boxes(capacity: int, h: int) -> np.ndarray:
    box = np.empty((box_rows(capacity), 2 * h))
    box[:, :h] = np.inf
    box[:, h:] = -np.inf
    return box


class IRKM:
    """A growing recursive-kernel network over inputs of dimension `dim`.

    `context_dims` leading input dimensions carry the Gamma context (0 disables it). `low_dims`
    leading input dimensions (and their context copies) are bounded in magnitude, as unit-norm
    features are: the numba32 engine keeps them in float32; the rest stay in float64.
    """

    # numba32: skip the blocks of slots that the position bound proves have K = 0 (bit-exact;
    # False computes every slot, for the tests that compare the two)
    position_bound = True
    # ... and, for live inputs, also bounds each row of a block its box keeps by its own position
    # (`_kernels.scan`'s row_test; bit-exact too): where slots are reused in any order, so that a
    # block of four holds nodes far apart (the semantic layer's); read when the step parameters are
    # built
    row_test = False
    # ... and the row test for replayed inputs too (a replay starts its sequences at places all
    # over the map, whose regions' blocks span rows far apart as much as the live input's do;
    # bit-exact as well; False: live inputs only, for the tests that compare the two)
    replay_row_test = True

    def __init__(self, params: LayerParams, dim: int, context_dims: int, n_labels: int = 0,
                 low_dims: int = 0, engine: str | None = None):
        params.validate()
        if dim < 1 or not (0 <= context_dims <= dim) or not (0 <= low_dims <= dim):
            raise ValueError(f"bad layer shape: dim={dim}, context_dims={context_dims}, low_dims={low_dims}")
        engine = default_engine() if engine is None else engine
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
        if engine != "numpy" and not _load_kernels():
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
        self.nbr_ = np.full((cap, _INITIAL_DEGREE), -1, dtype=np.int64)
        self.age_ = np.zeros((cap, _INITIAL_DEGREE), dtype=np.int64)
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
        self._bound = self._mirror and self._hi_cols.size > 0 and self.position_bound
        self.box_ = _empty_boxes(cap, self._hi_cols.size)
        self._tarr = np.zeros(cap)  # per-slot energies of the bounded pass
        self._skip = np.zeros(cap // 4, dtype=bool)
        self._pf, self._pf_for = None, None  # the compiled step's float parameters, and for which params
        self._args = None  # kernel_args, kept until an array is replaced (_ensure_capacity and the like)
        self._ref, self._ref_for = None, None  # kernel_ref, and the kernel_args tuple it holds

    # ----------------------------------------------------------------- views
    @property
    def n_seen_(self) -> int:
        """Inputs learned (the first two become nodes)."""
        return int(self._counts[0])

    @n_seen_.setter
    def n_seen_(self, value: int) -> None:
        self._counts[0] = value

    @property
    def scan_rows_(self) -> np.ndarray:
        """Slots the compiled passes computed, for live inputs [0] and replayed ones [1]."""
        return self._counts[1:3].copy()

    @property
    def scan_slots_(self) -> np.ndarray:
        """Slots the compiled passes covered (computed or skipped by the position bound), live [0]
        and replayed [1]."""
        return self._counts[3:5].copy()

    @property
    def weights_(self) -> np.ndarray:
        return self.state_[:, : self.dim]

    @property
    def contexts_(self) -> np.ndarray:
        return self.state_[:, self.dim :]

    @property
    def n_nodes(self) -> int:
        return len(self.id_to_slot_)

    @property
    def edges_(self) -> EdgeView:
        """The edges as {slot: {neighbour slot: age}} (a read-only view of the edge arrays)."""
        return self._edge_view

    @property
    def next_(self) -> Mapping:
        """The temporal counts P (Eq. 12) as {m: {n: count}}, the rows with a count (read-only)."""
        return _rows.RowView(self.trans_)

    @property
    def succ_slots_(self) -> np.ndarray:
        """Eq. 13's argmax_n P[m, n] of every slot m (the lowest slot on ties; -1: an empty row)."""
        return self.trans_.best

    def neighbours(self, slot: int) -> np.ndarray:
        """Slots joined to `slot` by an edge (a copy, in no particular order)."""
        return self.nbr_[slot, : self.deg_[slot]].copy()

    def has_edge(self, a: int, b: int) -> bool:
        return 0 <= a < self.high_ and bool(self.alive_[a]) and _edges.has(self.nbr_, self.deg_, a, b)

    @property
    def n_edges(self) -> int:
        return int(self.deg_[: self.high_].sum()) // 2

    @property
    def n_label_columns(self) -> int:
        return self._n_label_cols

    @property
    def labels_(self) -> _vcounts.DenseView:
        """The label counts V read (and written) as a dense matrix, a row per slot and a column per
        label: dense copies of the rows asked for (the counts themselves are `vcounts_`)."""
        return self._labels_view

    def replace_vcounts(self, v: np.ndarray) -> None:
        """Put a new array of sparse label counts in place (a wider one, or loaded)."""
        self.vcounts_ = v
        self._args = None

    def _widen(self) -> None:
        """After a step that said a row is full: room again in every row of the edge arrays and
        of the label counts (whichever filled)."""
        if np.any(self.deg_ >= self.nbr_.shape[1]):
            self._ensure_degree(self.nbr_.shape[1] + 1)
        v = self.vcounts_
        k = _vcounts.entries(v)
        if np.any(v[:, 0] >= k):
            self.replace_vcounts(_vcounts.widened(v, 2 * k))

    def live_slots(self) -> np.ndarray:
        """Slots of the live nodes, ascending."""
        return np.flatnonzero(self.alive_[: self.high_])

    def slot(self, node_id: int) -> int:
        try:
            return self.id_to_slot_[int(node_id)]
        except KeyError:
            raise KeyError(f"no node with id {node_id} in this layer") from None

    def label_of(self, slot: int) -> int:
        """argmax_l V[slot, l], or -1 when the node has no label counts."""
        return int(_vcounts.label_of(self.vcounts_, slot))

    def agreed_label(self, slot: int, margin: float) -> int:
        """`label_of(slot)` where the node's counts agree on it: the top count leads the next by at
        least `margin` times itself; -1 otherwise (split counts, or none)."""
        return int(_vcounts.agreed_label(self.vcounts_, slot, margin))

    def labels_of(self, slots: np.ndarray) -> np.ndarray:
        """`label_of` of each of `slots` (vectorized over the sparse rows)."""
        v = self.vcounts_
        k = _vcounts.entries(v)
        sub = v[np.asarray(slots, dtype=np.int64)]
        n = sub[:, 0].astype(np.int64)
        held = np.arange(k)[None, :] < n[:, None]
        vals = np.where(held, sub[:, 1 + k:], -np.inf)
        top = vals.max(axis=1) if k else np.full(sub.shape[0], -np.inf)
        cols = np.where(held & (vals == top[:, None]), sub[:, 1: 1 + k], np.inf)
        out = np.full(sub.shape[0], -1, dtype=np.int64)
        some = n > 0
        out[some] = cols[some].min(axis=1).astype(np.int64)
        return out

    # ----------------------------------------------------------------- growth
    def _ensure_capacity(self, n: int) -> None:
        cap = self.state_.shape[0]
        if n <= cap:
            return
        new = _doubled(cap, n)

        def grow(a: np.ndarray, fill) -> np.ndarray:
            b = np.full((new,) + a.shape[1:], fill, dtype=a.dtype)
            b[:cap] = a
            return b

        self.state_ = grow(self.state_, 0.0)
        self.sqnorm_ = grow(self.sqnorm_, np.inf)
        self.kernel_ = grow(self.kernel_, 0.0)
        self.regularity_ = grow(self.regularity_, 1.0)
        self.alive_ = grow(self.alive_, False)
        self.ids_ = grow(self.ids_, -1)
        self.pending_ = grow(self.pending_, -1)
        self.vcounts_ = grow(self.vcounts_, 0.0)
        self.low_ = grow(self.low_, 0.0)
        self.lown_ = grow(self.lown_, 0.0)
        self.hi_ = grow(self.hi_, 0.0)
        self.nbr_ = grow(self.nbr_, -1)
        self.age_ = grow(self.age_, 0)
        self.deg_ = grow(self.deg_, 0)
        self.trans_.grow(new)
        self._scratch = np.zeros(new)
        box = _empty_boxes(new, self._hi_cols.size)
        blocks, groups = cap // 4, box_rows(cap) - cap // 4
        box[:blocks] = self.box_[:blocks]  # the blocks' rows, then the groups' (numbered as before)
        box[new // 4 : new // 4 + groups] = self.box_[blocks:]
        self.box_ = box
        self._tarr = np.zeros(new)
        self._skip = np.zeros(new // 4, dtype=bool)
        self._args = None

    def _ensure_degree(self, n: int) -> None:
        """Room for n entries in every row of the edge arrays (doubling)."""
        width = self.nbr_.shape[1]
        if n <= width:
            return
        new = _doubled(width, n)
        nbr = np.full((self.nbr_.shape[0], new), -1, dtype=np.int64)
        nbr[:, :width] = self.nbr_
        age = np.zeros((self.age_.shape[0], new), dtype=np.int64)
        age[:, :width] = self.age_
        self.nbr_, self.age_ = nbr, age
        self._args = None

    def _keep_room(self, *slots: int) -> None:
        """Keep one free entry in the rows of `slots` (a step adds at most one to a row)."""
        width = self.nbr_.shape[1]
        if any(self.deg_[s] >= width for s in slots if s >= 0):
            self._ensure_degree(width + 1)

    def ensure_label_columns(self, n: int) -> None:
        """Columns of V for n labels (doubling); the sparse counts need no room for them."""
        if n > self._n_label_cols:
            self._n_label_cols = _doubled(self._n_label_cols, n)

    def _sqnorms(self, rows: np.ndarray) -> np.ndarray:
        """alpha1 |w|^2 + alpha2 |c|^2 per row, each row summed on its own (a matrix-vector
        product may round a row differently depending on the rows beside it, and then a loaded map
        would not continue bit for bit as the saved one)."""
        return (rows * rows * self._norm_weights).sum(axis=-1)

    def _refresh_norm(self, slots) -> None:
        if self._compiled:
            slots = np.atleast_1d(np.asarray(slots, dtype=np.int64))
            _kernels.refresh(self.state_, slots, self._norm_weights, self._low_cols, self._hi_cols, self.sqnorm_,
                             self._mirror, self.low_, self.lown_, self.hi_, self.alive_, self.box_)
            return
        self.sqnorm_[slots] = self._sqnorms(self.state_[slots])

    def _new_node(self, weight: np.ndarray, context: np.ndarray, kernel: float, anchor: int = -1) -> int:
        if self.free_:
            slot = heapq.heappop(self.free_)
        else:
            slot = self.high_
            self._ensure_capacity(slot + 1)
            self.high_ += 1
        self.state_[slot, : self.dim] = weight
        self.state_[slot, self.dim :] = context
        self._refresh_norm(slot)
        self.kernel_[slot] = kernel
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

    def _age_edges(self, slot: int) -> bool:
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

    def energies(self, x: np.ndarray, context: np.ndarray) -> np.ndarray:
        """T_j = -ln K_j(t) = d_j / (2 sigma_i^2) + (1 - K_j(t-1)) / sigma^2 for every slot in
        [0, high_) (inf for dead slots). The winner is chosen on T, not on K: far from every node
        all K underflow to 0 and argmax K would pick slot 0, while T still orders the nodes."""
        p = self.params
        n = self.high_
        q = np.concatenate((p.alpha1 * x, p.alpha2 * context))
        qn = p.alpha1 * float(x @ x) + p.alpha2 * float(context @ context)
        t = self.state_[:n] @ q
        t *= -2.0
        t += self.sqnorm_[:n]
        t += qn
        np.maximum(t, 0.0, out=t)  # rounding; free slots stay at inf
        t *= self._c_input
        t += self._c_recursion
        t -= self._c_recursion * self.kernel_[:n]
        return t

    def kernel_values(self, x: np.ndarray, context: np.ndarray) -> np.ndarray:
        """K_j(t) for every slot in [0, high_) (0 for dead slots), from the carried K_j(t-1)."""
        return np.exp(-self.energies(x, context))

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

    def _step_params(self) -> np.ndarray:
        """The float parameters of the compiled step (`_kernels.learn_step`), for these params."""
        if self._pf_for is not self.params:
            p, k = self.params, _kernels
            pf = np.zeros(k.N_PARAMS)
            pf[k.P_BETA], pf[k.P_C_IN], pf[k.P_C_REC], pf[k.P_ZERO_T] = p.beta, self._c_input, self._c_recursion, k.BOUND_T
            pf[k.P_RHO_A], pf[k.P_RHO_R], pf[k.P_GAMMA_B], pf[k.P_GAMMA_N] = p.rho_a, p.rho_r, p.gamma_b, p.gamma_n
            pf[k.P_TAU_B], pf[k.P_TAU_N], pf[k.P_LAM] = p.tau_b, p.tau_n, p.lam
            pf[k.P_PSI] = getattr(p, "psi", 1.0)
            pf[k.P_PHI_PLUS], pf[k.P_PHI_MINUS], pf[k.P_GLITCH] = p.phi_plus, p.phi_minus, p.glitch_activity
            pf[k.P_A_MAX] = p.a_max
            pf[k.P_RHO_LABEL] = p.rho_label if self._label_test else 0.0
            pf[k.P_ROW_TEST] = (2.0 if self.replay_row_test else 1.0) if self.row_test else 0.0
            self._pf, self._pf_for = pf, p
        return self._pf

    def _step(self, x: np.ndarray, label: int, learn: bool, insert: bool, temporal: bool) -> StepResult:
        if learn and self.n_seen_ < 2:
            if insert:
                return self._seed_node(x, label)
            learn = False  # a layer still seeding its first two nodes learns nothing from replay
        if self._compiled:
            return self._compiled_step(x, label, learn, insert, temporal)
        context = self.global_context()
        t = self.energies(x, context)
        np.exp(np.negative(t), out=self.kernel_[: self.high_])
        best = int(np.argmin(t))
        t[best] = np.inf
        second = int(np.argmin(t)) if self.n_nodes > 1 else -1
        activity = float(self.kernel_[best])
        if not learn:
            self.prev_winner_ = best
            return StepResult(best, best, second, activity, False)

        p = self.params
        self.n_seen_ += 1
        if temporal:
            self._judge_glitch(best, second)
        stale = self._age_edges(best)
        inserted = insert and second >= 0 and (
            (activity < p.rho_a and self.regularity_[best] < p.rho_r and self.may_insert(best, label))
            or self.label_inserts(best, label, activity)  # the episodic layer's LayerParams.rho_label
        )
        if inserted:
            w = 0.5 * (x + self.state_[best, : self.dim])
            c = 0.5 * (context + self.state_[best, self.dim :])
            # an input unlike every node: a glitch, or a new place; the next live input decides
            glitch = temporal and activity < p.glitch_activity and self.prev_winner_ >= 0
            winner = self._new_node(w, c, activity, anchor=self.prev_winner_ if glitch else -1)
            self.connect(winner, best)
            self.connect(winner, second)
            self.disconnect(best, second)
            if label >= 0:
                _vcounts.set_one(self.vcounts_, winner, label)
                self._widen()
        else:
            winner = best
            if second >= 0:
                self.connect(best, second)
            self._adapt(best, x, context, label)
            if label >= 0:
                self._count_label(best, label)
        if stale:  # (connect() above only ever makes an edge younger)
            self._drop_old_edges(best)
        if temporal:
            self._count_transition(self.prev_winner_, winner)
        self.prev_winner_ = winner
        return StepResult(winner, best, second, activity, inserted)

    def _compiled_step(self, x: np.ndarray, label: int, learn: bool, insert: bool, temporal: bool) -> StepResult:
        """`_step` on the compiled engines: one call of `_kernels.learn_step`, then the Python-side
        indexes (a new node's id, the free slots, the temporal count)."""
        new_slot = self.new_slot()
        prev = self.prev_winner_
        out = _kernels.step(x, label, learn, insert, temporal, self._semantic, new_slot, prev, self.high_,
                            self.kernel_ref(), self._zero, self._mirror, self._bound)
        return self.stepped(prev, out, learn, temporal)

    def new_slot(self) -> int:
        """The slot a node made by the next compiled step takes (the smallest free one, or the next
        unused one), with room for it."""
        free = self.free_
        slot = free[0] if free else self.high_
        if slot >= self.state_.shape[0]:
            self._ensure_capacity(slot + 1)
        return slot

    def kernel_args(self) -> tuple:
        """The layer's parameters and arrays in the order the compiled steps take them
        (`_kernels.learn_step`, and each layer's in `replay` and `frame`: after its new slot,
        previous winner and used range, before the float32 zero and the flags). Built once and
        kept: every method that replaces one of these arrays drops it (`check_consistency` checks
        that the kept one holds the layer's arrays)."""
        args = self._args
        if self._stale(args):
            args = self._args = self._fresh_kernel_args()
        return args

    def _stale(self, args) -> bool:
        """Whether a kept `kernel_args` tuple no longer holds the layer's parameters and arrays:
        none kept, other params, or one array of each group that is replaced together replaced
        (the per-slot arrays, the edge arrays, the label counts), so that a replacement that forgot
        to drop the tuple is seen here."""
        return (args is None or self._pf_for is not self.params or args[0] is not self._pf
                or args[6] is not self.state_ or args[16] is not self.nbr_ or args[14] is not self.vcounts_)

    def __getstate__(self):  # (copy, pickle) a copy builds its own kernel_ref: the compiled object holds these arrays
        state = self.__dict__.copy()
        state["_ref"] = state["_ref_for"] = None
        return state

    def kernel_ref(self):
        """`kernel_args` as one `_kernels.LayerRef` (the same arrays), which the compiled calls from
        Python take in their place: one argument to unbox instead of 26. Built again only when
        `kernel_args` is."""
        a = self._ref_for
        if a is not self._args or self._stale(a):
            args = self.kernel_args()
            if a is not args:
                self._ref, self._ref_for = _kernels.layer_ref(*args), args
        return self._ref

    def pairs_ref(self):
        """The temporal counts' arrays (`trans_`) as one `_kernels.PairsRef`, for the compiled frame."""
        return self.trans_.ref(_kernels.pairs_ref)

    def _fresh_kernel_args(self) -> tuple:
        low, lown = (self.low_, self.lown_) if self._mirror else (self.state_, self.sqnorm_)
        return (self._step_params(), self.dim, self.context_dims, self._norm_weights, self._low_cols, self._hi_cols,
                self.state_, low, lown, self.hi_, self.alive_, self.kernel_, self.regularity_, self.sqnorm_,
                self.vcounts_, self.pending_, self.nbr_, self.age_, self.deg_, self.box_, self._q, self._qlow,
                self._scratch, self._tarr, self._skip, self._counts)

    def stepped(self, prev: int, out: tuple, learn: bool, temporal: bool, counted: bool = False) -> StepResult:
        """The Python side of a compiled step that `prev` won before: `out` is `learn_step`'s
        (winner, best, second, activity, inserted, rows, full); a new node's id and slot, wider
        edge rows when one filled, the temporal count (unless `counted`: the compiled frame counted
        it), the last winner. (The step counted itself: `_counts`.)"""
        winner, best, second, activity, inserted, rows, full = out
        if not learn:
            self.prev_winner_ = best
            return StepResult(best, best, second, activity, False)
        if inserted:
            self.adopt_new_slot(winner)
        if full:
            self._widen()
        if temporal and not counted:
            self._count_transition(prev, winner)
        self.prev_winner_ = winner
        return StepResult(winner, best, second, activity, inserted)

    def adopt_new_slot(self, slot: int) -> None:
        """The indexes for a node a compiled step has just made at `slot` (the smallest free slot,
        or the next unused one): the free heap or the used range, and a new id."""
        free = self.free_
        if free and free[0] == slot:
            heapq.heappop(free)
        elif slot == self.high_ and not free:
            self.high_ += 1
        else:
            raise AssertionError(f"slot {slot} is not the next free slot")
        self.ids_[slot] = self.next_id_
        self.id_to_slot_[self.next_id_] = slot
        self.next_id_ += 1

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

    def _seed_node(self, x: np.ndarray, label: int) -> StepResult:
        """The first two inputs become the first two nodes, joined by an edge."""
        context = self.global_context()
        slot = self._new_node(x, context, 1.0)
        if label >= 0:
            _vcounts.set_one(self.vcounts_, slot, label)
            self._widen()
        if self.n_seen_ == 1:
            other = int(self.live_slots()[0])
            self.connect(slot, other)
        self._count_transition(self.prev_winner_, slot)
        self.prev_winner_ = slot
        self.n_seen_ += 1
        return StepResult(slot, slot, -1, 1.0, True)

    def _adapt(self, best: int, x: np.ndarray, context: np.ndarray, label: int) -> None:
        """Eq. 9 increments for the winner and its neighbours, then Eq. 10 habituation (the NumPy
        engine; the compiled ones do it inside `_kernels.learn_step`)."""
        p = self.params
        slots = np.empty(self.deg_[best] + 1, dtype=np.int64)
        slots[0] = best
        slots[1:] = self.nbr_[best, : self.deg_[best]]
        r = self.regularity_[slots]
        rates = np.full(slots.size, p.gamma_n)
        rates[0] = p.gamma_b
        rates *= r
        rates *= self.rate_factor(best, label)
        rows = self.state_[slots]
        rows += rates[:, None] * (np.concatenate((x, context)) - rows)
        self.state_[slots] = rows
        self.sqnorm_[slots] = self._sqnorms(rows)
        taus = np.full(slots.size, p.tau_n)
        taus[0] = p.tau_b
        self.regularity_[slots] = r + taus * (p.lam * (1.0 - r) - 1.0)

    def _count_label(self, slot: int, label: int) -> None:
        """Eq. 19-21: reward the input's label, penalise the others, clamp at 0 (`_vcounts.count`)."""
        p = self.params
        _vcounts.count(self.vcounts_, slot, label, p.phi_plus, p.phi_minus)
        if _vcounts.full(self.vcounts_, slot):
            self._widen()

    def _count_transition(self, prev: int, cur: int) -> None:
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
            lone, glitches = _kernels.prune_scan(self.alive_, self.deg_, self.pending_, self.high_)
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
            _kernels.box_block(self.hi_, self.alive_, slot >> 2, -1, self.box_)
        heapq.heappush(self.free_, slot)
        if self.prev_winner_ == slot:
            self.prev_winner_ = -1
        self.on_remove(slot)
        return node_id

    def on_remove(self, slot: int) -> None:
        """Hook for a layer's own per-node structures."""

    # ----------------------------------------------------------------- checks
    def check_consistency(self) -> None:
        """Raise AssertionError if any index structure disagrees with the live set."""
        # (whole-array operations: a map of 100,000 places is checked in well under a second)
        n = self.high_
        slots = self.live_slots()
        ids = np.fromiter(self.id_to_slot_.values(), dtype=np.int64, count=len(self.id_to_slot_))
        assert np.array_equal(np.sort(ids), slots), "id map and live set differ"
        alive = self.alive_[:n]
        dead = ~alive
        assert not self.deg_[:n][dead].any(), "a dead slot has edges"
        deg = self.deg_[:n]
        a, i = np.nonzero(np.arange(self.nbr_.shape[1])[None, :] < deg[:, None])
        b, age = self.nbr_[a, i], self.age_[a, i]
        bad = (b < 0) | (b >= n) | (b == a)
        bad[~bad] = ~alive[b[~bad]]
        assert not bad.any(), f"dangling or self edge {a[bad][:1]}-{b[bad][:1]}"
        key = a * n + b
        order = np.argsort(key, kind="stable")
        assert np.unique(key).size == key.size, f"slot {a[order][np.flatnonzero(np.diff(key[order]) == 0)][:1]} lists a neighbour twice"
        back = np.argsort(b * n + a, kind="stable")  # the same edges seen from their other end
        assert np.array_equal(key[order], (b * n + a)[back]) and np.array_equal(age[order], age[back]), \
            "asymmetric edge"
        t = self.trans_
        assert np.array_equal(t.best, t.argmax_all()), "kept successor of a slot differs from P's argmax"
        joined, same = t.consistent(alive)
        assert joined, "temporal pair of a dead slot"
        assert same, "temporal index inconsistent"
        assert len(t) == int(t.sdeg.sum()), "temporal index lists another number of pairs"
        free = np.asarray(self.free_, dtype=np.int64)
        assert not (free.size and alive[free[free < n]].any()), "free slot is alive"
        r = self.regularity_[slots]
        lo = 1.0 - 1.0 / self.params.lam
        assert np.all(r <= 1.0 + 1e-12) and np.all(r >= lo - 1e-9), "regularity out of range"
        if self._bound:
            self._check_boxes()
        if self._args is not None and self._args[0] is self._pf:
            kept = self._args
            assert all(a is b for a, b in zip(kept, self._fresh_kernel_args())), "kept kernel arguments are stale"
            if self._ref_for is kept:  # the compiled object holds the same arrays (boxed back: the same objects)
                held = _kernels.fields(self._ref)
                assert all(a is b for a, b in zip(held, kept) if isinstance(b, np.ndarray)), \
                    "kept kernel object holds other arrays"

    def _check_boxes(self) -> None:
        """Every block's box is the box of its live slots' high columns, and every group's box the
        union of its blocks' (what the bounded pass may skip on), exactly: `_kernels.box_block`
        takes them afresh, so a box that merely holds its rows is a box that was not kept."""
        h, blocks = self._hi_cols.size, self.state_.shape[0] // 4
        box = self.box_
        assert box.shape[0] == box_rows(self.state_.shape[0]), "box array of the wrong size"
        # every block's box from its live rows, whole-array (free and unused rows: inf / -inf)
        live = self.alive_.copy()
        live[self.high_:] = False
        lo = np.where(live[:, None], self.hi_, np.inf).reshape(blocks, 4, h).min(1)
        hi = np.where(live[:, None], self.hi_, -np.inf).reshape(blocks, 4, h).max(1)
        some = live.reshape(blocks, 4).any(1)
        good = np.all(box[:blocks, :h] == lo, 1) & np.all(box[:blocks, h:] == hi, 1)
        bad = np.flatnonzero(some & ~good)
        assert not bad.size, f"block {bad[:1]}'s box is not the box of its live slots"
        bad = np.flatnonzero(~some & ~np.all(box[:blocks, :h] > box[:blocks, h:], 1))
        assert not bad.size, f"block {bad[:1]} has no live slot but a box"
        groups = box.shape[0] - blocks
        pad = groups * BOX_GROUP - blocks
        part_lo = np.concatenate((box[:blocks, :h], np.full((pad, h), np.inf))).reshape(groups, BOX_GROUP, h).min(1)
        part_hi = np.concatenate((box[:blocks, h:], np.full((pad, h), -np.inf))).reshape(groups, BOX_GROUP, h).max(1)
        good = np.all(box[blocks:, :h] == part_lo, 1) & np.all(box[blocks:, h:] == part_hi, 1)
        bad = np.flatnonzero(~good)
        assert not bad.size, f"group {bad[:1]}'s box is not the union of its blocks'"

    # ----------------------------------------------------------------- persistence
    def edge_table(self) -> np.ndarray:
        """The edges once each as int64 rows (a, b, age), slot a < slot b, sorted (so that the saved
        state does not depend on the order in which rows were filled)."""
        deg = self.deg_[: self.high_]
        rows, i = np.nonzero(np.arange(self.nbr_.shape[1])[None, :] < deg[:, None])
        cols, ages = self.nbr_[rows, i], self.age_[rows, i]
        keep = rows < cols
        edges = np.column_stack((rows[keep], cols[keep], ages[keep])).astype(np.int64).reshape(-1, 3)
        return edges[np.lexsort((edges[:, 1], edges[:, 0]))]

    def get_state(self, copy: bool = True) -> tuple[dict[str, np.ndarray], dict]:
        """Everything learned and carried, as arrays plus JSON-able scalars; with copy=False the
        per-slot arrays are views of the layer's own (a save that writes them at once), the rest
        fresh. Whole-array operations: no Python object per node, edge or count."""
        n = self.high_
        edges = self.edge_table()
        take = (lambda a: a[:n].copy()) if copy else (lambda a: a[:n])
        arrays = {
            "state": take(self.state_),
            "kernel": take(self.kernel_),
            "regularity": take(self.regularity_),
            "alive": take(self.alive_),
            "ids": take(self.ids_),
            "pending": take(self.pending_),
            "label_counts": _vcounts.triplets(self.vcounts_, n),  # (slot, column, count) of every count > 0
            "edges": edges,
            "temporal": self.trans_.table(n),
            "free": np.array(sorted(self.free_), dtype=np.int64),
        }
        meta = {
            "dim": self.dim,
            "context_dims": self.context_dims,
            "high": self.high_,
            "next_id": self.next_id_,
            "prev_winner": self.prev_winner_,
            "n_seen": self.n_seen_,
        }
        return arrays, meta

    def set_state(self, arrays: dict[str, np.ndarray], meta: dict) -> None:
        n = int(meta["high"])
        if arrays["state"].shape != (n, self.dim + self.context_dims):
            raise ValueError(f"layer state has shape {arrays['state'].shape}, expected {(n, self.dim + self.context_dims)}")
        self._ensure_capacity(max(n, 1))
        if "labels" in arrays:  # a map saved with dense counts
            self.ensure_label_columns(arrays["labels"].shape[1])
            self.replace_vcounts(_vcounts.from_dense(arrays["labels"], self.state_.shape[0]))
        else:
            counts = arrays["label_counts"]
            self.ensure_label_columns(int(counts[:, 1].max()) + 1 if counts.size else 1)
            self.replace_vcounts(_vcounts.from_triplets(counts, self.state_.shape[0]))
        self.high_ = n
        self.state_[:n] = arrays["state"]
        self.kernel_[:n] = arrays["kernel"]
        self.regularity_[:n] = arrays["regularity"]
        self.alive_[:n] = arrays["alive"]
        self.ids_[:n] = arrays["ids"]
        # maps saved before confirmation existed: every node counts as confirmed
        self.pending_[:n] = arrays["pending"] if "pending" in arrays else -1
        self._refresh_norm(np.arange(n))
        self.sqnorm_[:n][~self.alive_[:n]] = np.inf
        if self._bound:  # the boxes of the live slots only
            _kernels.boxes(self.hi_, self.alive_, n, self.box_)
        live = self.live_slots()
        self.id_to_slot_ = {int(self.ids_[s]): int(s) for s in live}
        edges = arrays["edges"]
        self.nbr_[:] = -1
        self.age_[:] = 0
        self.deg_[:] = 0
        if edges.size:  # (whole-array operations: the rows as connecting the edges one by one fills them)
            a, b, age = edges[:, 0], edges[:, 1], edges[:, 2]
            bad = (a < 0) | (a >= n) | (b < 0) | (b >= n) | (a == b)
            if not bad.any():
                bad = ~(self.alive_[a] & self.alive_[b])
            if bad.any():
                k = int(np.argmax(bad))
                raise ValueError(f"layer edge {a[k]}-{b[k]} does not join two different live nodes")
            key = np.minimum(a, b) * n + np.maximum(a, b)
            order = np.argsort(key, kind="stable")
            twice = np.flatnonzero(np.diff(key[order]) == 0)
            if twice.size:
                k = int(order[twice[0] + 1])
                raise ValueError(f"layer edge {a[k]}-{b[k]} is listed twice")
            counts = np.bincount(np.concatenate((a, b)), minlength=n)
            self._ensure_degree(int(counts.max()) + 1)
            rows, cols, ages = np.concatenate((a, b)), np.concatenate((b, a)), np.concatenate((age, age))
            order = np.lexsort((cols, rows))
            r = rows[order]
            pos = np.arange(r.size) - np.searchsorted(r, r)
            self.nbr_[r, pos] = cols[order]
            self.age_[r, pos] = ages[order]
            self.deg_[:n] = counts[:n]
        temporal = arrays["temporal"]
        self.trans_.load(temporal[:, 0], temporal[:, 1], temporal[:, 2])
        self.free_ = [int(s) for s in arrays["free"]]
        heapq.heapify(self.free_)
        self.next_id_ = int(meta["next_id"])
        self.prev_winner_ = int(meta["prev_winner"])
        self.n_seen_ = int(meta["n_seen"])
