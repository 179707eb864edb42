"""The compiled engine's side of a layer (`IRKM`'s mixin): its parameters and arrays as the
kernels take them (`kernel_args`, `kernel_ref`), a compiled step and its Python-side indexes
(`stepped`, `adopt_new_slot`), and the growth of the slot and edge arrays (`ensure_capacity`,
`widen`), which drops the kept arguments."""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np

from topomem.engine import BOX_GROUP
from topomem.engine import vcounts as _vcounts

_loaded = None  # the compiled kernels module, imported with numba when a compiled layer is first built


def load_kernels() -> bool:
    """Import the compiled kernels (numba) once; False if numba is missing or broken."""
    global _loaded
    if _loaded is None:
        try:
            from topomem.engine import kernels as k
        except ImportError:  # the reference engine still works
            return False
        _loaded = k
    return True


def kernels():
    """The compiled kernels module (`topomem.engine.kernels`), or None where numba does not import."""
    load_kernels()
    return _loaded


def doubled(size: int, n: int) -> int:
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


def empty_boxes(capacity: int, h: int) -> np.ndarray:
    """A box array for `capacity` slots and h high columns, every box empty (min > max)."""
    box = np.empty((box_rows(capacity), 2 * h))
    box[:, :h] = np.inf
    box[:, h:] = -np.inf
    return box


@dataclass(slots=True)
class StepResult:
    """What one step of a layer decided. Slots are internal; ids are public."""

    winner: int  # slot of the node that represents this input (the new node after an insertion)
    best: int  # slot of the best-matching node before any insertion
    second: int  # slot of the second best (-1 if the layer has one node)
    activity: float  # a_b = K_b in (0, 1]
    inserted: bool


class CompiledLayer:
    """`IRKM`'s compiled-engine adapter and array growth (a mixin: the arrays are the layer's)."""

    @property
    def compiled(self) -> bool:
        """Whether the layer steps on a compiled engine (numba, numba32)."""
        return self._compiled

    @property
    def mirror(self) -> bool:
        """Whether the low columns are mirrored in float32 (numba32)."""
        return self._mirror

    @property
    def zero(self):
        """The zero of the low columns' type (float32 on numba32), as the kernels take it."""
        return self._zero

    @property
    def use_bound(self) -> bool:
        """Whether the compiled pass skips the blocks the position bound puts at K = 0."""
        return self._bound

    def kernel_written(self, slot: int = -1) -> None:
        """Say that K (`kernel_`) was written from outside the compiled step at `slot` (-1: anywhere):
        the compiled pass then writes K = 0 again where it skips those slots. (It writes K = 0 only
        on the groups of 64 slots that may hold K != 0; `check_consistency` checks the others.)"""
        if slot < 0:
            self._kdirty[:] = True
        else:
            self._kdirty[slot >> 6] = True

    @property
    def kept_kernel_args(self):
        """The kept `kernel_args` tuple (None once an array was replaced): the same object while
        the arrays the kernels hold are the layer's."""
        return self._args

    def widen(self) -> None:
        """After a step that said a row is full: room again in every row of the edge arrays and
        of the label counts (whichever filled)."""
        if np.any(self.deg_ >= self.nbr_.shape[1]):
            self._ensure_degree(self.nbr_.shape[1] + 1)
        v = self.vcounts_
        k = _vcounts.entries(v)
        if np.any(v[:, 0] >= k):
            self.replace_vcounts(_vcounts.widened(v, 2 * k))

    # ----------------------------------------------------------------- growth
    def ensure_capacity(self, n: int) -> None:
        cap = self.state_.shape[0]
        if n <= cap:
            return
        new = doubled(cap, n)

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
        box = empty_boxes(new, self._hi_cols.size)
        blocks, groups = cap // 4, box_rows(cap) - cap // 4
        box[:blocks] = self.box_[:blocks]  # the blocks' rows, then the groups' (numbered as before)
        box[new // 4 : new // 4 + groups] = self.box_[blocks:]
        self.box_ = box
        self._tarr = np.zeros(new)
        self._skip = np.zeros(new // 4, dtype=bool)
        kd = np.ones((new + 63) // 64, dtype=bool)
        kd[: self._kdirty.size] = self._kdirty
        self._kdirty = kd
        self._args = None

    def _ensure_degree(self, n: int) -> None:
        """Room for n entries in every row of the edge arrays (doubling)."""
        width = self.nbr_.shape[1]
        if n <= width:
            return
        new = doubled(width, n)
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

    def _step_params(self) -> np.ndarray:
        """The float parameters of the compiled step (`kernels.learn_step`), for these params."""
        if self._pf_for is not self.params:
            p, k = self.params, kernels()
            pf = np.zeros(k.N_PARAMS)
            pf[k.P_BETA], pf[k.P_C_IN], pf[k.P_C_REC], pf[k.P_ZERO_T] = p.beta, self._c_input, self._c_recursion, k.BOUND_T
            pf[k.P_RHO_A], pf[k.P_RHO_R], pf[k.P_GAMMA_B], pf[k.P_GAMMA_N] = p.rho_a, p.rho_r, p.gamma_b, p.gamma_n
            pf[k.P_TAU_B], pf[k.P_TAU_N], pf[k.P_LAM] = p.tau_b, p.tau_n, p.lam
            pf[k.P_PSI] = getattr(p, "psi", 1.0)
            pf[k.P_PHI_PLUS], pf[k.P_PHI_MINUS], pf[k.P_GLITCH] = p.phi_plus, p.phi_minus, p.glitch_activity
            pf[k.P_A_MAX] = p.a_max
            pf[k.P_RHO_LABEL] = p.rho_label if self._label_test else 0.0
            pf[k.P_ROW_TEST] = (2.0 if self._replay_rows else 1.0) if self.row_test else 0.0
            self._pf, self._pf_for = pf, p
        return self._pf

    def _compiled_step(self, x: np.ndarray, label: int, learn: bool, insert: bool, temporal: bool) -> StepResult:
        """`_step` on the compiled engines: one call of `kernels.learn_step`, then the Python-side
        indexes (a new node's id, the free slots, the temporal count)."""
        new_slot = self.new_slot()
        prev = self.prev_winner_
        out = kernels().step(x, label, (learn, insert, temporal, self._semantic, False), new_slot, prev, self.high_,
                             self.kernel_ref(), (self._zero, self._mirror, self._bound))
        return self.stepped(prev, out, learn, temporal)

    def new_slot(self) -> int:
        """The slot a node made by the next compiled step takes (the smallest free one, or the next
        unused one), with room for it."""
        free = self.free_
        slot = free[0] if free else self.high_
        if slot >= self.state_.shape[0]:
            self.ensure_capacity(slot + 1)
        return slot

    def kernel_args(self) -> tuple:
        """The layer's parameters and arrays in the order the compiled steps take them
        (`kernels.learn_step`, and each layer's in `replay` and `frame`: after its new slot,
        previous winner and used range, before the float32 zero and the flags). Built once and
        kept: every method that replaces one of these arrays drops it (`check_consistency` checks
        that the kept one holds the layer's arrays)."""
        args = self._args
        if self._stale(args):
            args = self._args = self.fresh_kernel_args()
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
        """`kernel_args` as one `kernels.LayerRef` (the same arrays), which the compiled calls from
        Python take in their place: one argument to unbox instead of 26. Built again only when
        `kernel_args` is."""
        a = self._ref_for
        if a is not self._args or self._stale(a):
            args = self.kernel_args()
            if a is not args:
                self._ref, self._ref_for = kernels().layer_ref(args), args
        return self._ref

    def pairs_ref(self):
        """The temporal counts' arrays (`trans_`) as one `kernels.PairsRef`, for the compiled frame."""
        return self.trans_.ref(kernels().pairs_ref)

    def fresh_kernel_args(self) -> tuple:
        low, lown = (self.low_, self.lown_) if self._mirror else (self.state_, self.sqnorm_)
        return (self._step_params(), self.dim, self.context_dims, self._norm_weights, self._low_cols, self._hi_cols,
                self.state_, low, lown, self.hi_, self.alive_, self.kernel_, self.regularity_, self.sqnorm_,
                self.vcounts_, self.pending_, self.nbr_, self.age_, self.deg_, self.box_, self._q, self._qlow,
                self._scratch, self._tarr, self._skip, self._counts, self._kdirty)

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
            self.widen()
        if temporal and not counted:
            self.count_transition(prev, winner)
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
