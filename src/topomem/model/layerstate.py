"""A layer's checks and persistence (`IRKM`'s mixin): `check_consistency` over its indexes and
boxes, and `get_state` / `set_state`, whole-array operations with no Python object per node."""

from __future__ import annotations

import heapq

import numpy as np

from topomem.engine import BOX_GROUP
from topomem.engine import vcounts as _vcounts
from topomem.model.compiledlayer import box_rows, kernels


class LayerState:
    """`IRKM`'s consistency checks and saved state (a mixin: the arrays are the layer's)."""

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
            clean = np.repeat(~self._kdirty, 64)[: self.kernel_.size]
            assert not self.kernel_[clean].any(), "a K != 0 in a group of slots marked as all 0 (kernel_written not said)"
        if self._args is not None and self._args[0] is self._pf:
            kept = self._args
            assert all(a is b for a, b in zip(kept, self.fresh_kernel_args())), "kept kernel arguments are stale"
            if self._ref_for is kept:  # the compiled object holds the same arrays (boxed back: the same objects)
                held = kernels().fields(self._ref)
                assert all(a is b for a, b in zip(held, kept) if isinstance(b, np.ndarray)), \
                    "kept kernel object holds other arrays"

    def _check_boxes(self) -> None:
        """Every block's box is the box of its live slots' high columns, and every group's box the
        union of its blocks' (what the bounded pass may skip on), exactly: `kernels.box_block`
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
        self.ensure_capacity(max(n, 1))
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
        self.kernel_written()
        self.regularity_[:n] = arrays["regularity"]
        self.alive_[:n] = arrays["alive"]
        self.ids_[:n] = arrays["ids"]
        # maps saved before confirmation existed: every node counts as confirmed
        self.pending_[:n] = arrays["pending"] if "pending" in arrays else -1
        self.refresh_norm(np.arange(n))
        self.sqnorm_[:n][~self.alive_[:n]] = np.inf
        if self._bound:  # the boxes of the live slots only
            kernels().boxes(self.hi_, self.alive_, n, self.box_)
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
