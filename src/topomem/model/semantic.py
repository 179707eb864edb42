"""SMN: the semantic layer, a sparse map of labelled regions on top of the EPMN (SPEC section 3).

It is the same I-RKM; what differs is the insertion gate (a new region only where the winner's
label disagrees with the input's) and the psi-scaled learning when the label is right (Eq. 16).
"""

from __future__ import annotations

import numpy as np

from topomem.engine import threads
from topomem.model.irkm import IRKM


class SemanticLayer(IRKM):
    """Regions over EPMN weights. Inputs are EPMN winner weights; labels are V column indices."""

    _semantic = True  # the compiled step applies may_insert and rate_factor below
    # a region's slot is the smallest free one when it is made, wherever it lies: the live pass bounds
    # each row by its own position (IRKM.row_test)
    row_test = True

    def may_insert(self, best: int, label: int) -> bool:
        return label < 0 or self.label_of(best) != label

    def rate_factor(self, best: int, label: int) -> float:
        if label >= 0 and self.label_of(best) == label:
            return self.params.psi
        return 1.0

    def regions_of(self, weights: np.ndarray) -> np.ndarray:
        """Slot of the region (nearest SMN weight) for each row of `weights`; no recursion."""
        live = self.live_slots()
        w = self.weights_[live]
        with threads.limit(self.threads):
            d = (weights * weights).sum(1)[:, None] - 2.0 * weights @ w.T + (w * w).sum(1)[None, :]
        return live[np.argmin(d, axis=1)]
