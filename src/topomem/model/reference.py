"""The NumPy reference engine of a layer's step (`IRKM`'s mixin): the same equations as the
compiled kernels as NumPy array operations (one BLAS matrix-vector product per step), which the
tests hold the compiled engines against; also the seeding of a layer's first two nodes."""

from __future__ import annotations

import numpy as np

from topomem.engine import vcounts as _vcounts
from topomem.model.compiledlayer import StepResult


class ReferenceStep:
    """`IRKM`'s step on the NumPy engine (a mixin: the arrays are the layer's)."""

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
        stale = self.age_edges(best)
        inserted = insert and second >= 0 and (
            (activity < p.rho_a and self.regularity_[best] < p.rho_r and self.may_insert(best, label))
            or self.label_inserts(best, label, activity)  # the episodic layer's LayerParams.rho_label
        )
        if inserted:
            w = 0.5 * (x + self.state_[best, : self.dim])
            c = 0.5 * (context + self.state_[best, self.dim :])
            # an input unlike every node: a glitch, or a new place; the next live input decides
            glitch = temporal and activity < p.glitch_activity and self.prev_winner_ >= 0
            winner = self.new_node(w, c, activity, anchor=self.prev_winner_ if glitch else -1)
            self.connect(winner, best)
            self.connect(winner, second)
            self.disconnect(best, second)
            if label >= 0:
                _vcounts.set_one(self.vcounts_, winner, label)
                self.widen()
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
            self.count_transition(self.prev_winner_, winner)
        self.prev_winner_ = winner
        return StepResult(winner, best, second, activity, inserted)

    def _seed_node(self, x: np.ndarray, label: int) -> StepResult:
        """The first two inputs become the first two nodes, joined by an edge."""
        context = self.global_context()
        slot = self.new_node(x, context, 1.0)
        if label >= 0:
            _vcounts.set_one(self.vcounts_, slot, label)
            self.widen()
        if self.n_seen_ == 1:
            other = int(self.live_slots()[0])
            self.connect(slot, other)
        self.count_transition(self.prev_winner_, slot)
        self.prev_winner_ = slot
        self.n_seen_ += 1
        return StepResult(slot, slot, -1, 1.0, True)

    def _adapt(self, best: int, x: np.ndarray, context: np.ndarray, label: int) -> None:
        """Eq. 9 increments for the winner and its neighbours, then Eq. 10 habituation (the NumPy
        engine; the compiled ones do it inside `kernels.learn_step`)."""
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
