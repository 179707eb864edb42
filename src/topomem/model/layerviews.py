"""A layer's read-only views (`IRKM`'s mixin): node counts, weights, edges, successors, labels."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from topomem.engine import edges as _edges
from topomem.engine import rows as _rows
from topomem.engine import vcounts as _vcounts


class LayerViews:
    """`IRKM`'s views of its learned state (a mixin: the arrays are the layer's)."""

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
    def edges_(self) -> Mapping:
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
