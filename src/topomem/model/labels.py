"""Place labels: the open-ended vocabulary behind the columns of the label matrix V (SPEC 4).

V itself lives in each layer, stored sparsely (`IRKM.vcounts_`: per node its nonzero counts,
`_vcounts`; `IRKM.labels_` reads it as the dense matrix, a row per node and a column per label).
This class maps the user's strings to those columns and back.
"""

from __future__ import annotations

from topomem.model.checks import check_label_text


class LabelSet:
    """Strings <-> column indices, in order of first appearance (so the map is deterministic)."""

    def __init__(self, names: list[str] | None = None):
        self.names: list[str] = []
        self._index: dict[str, int] = {}
        for n in names or []:
            self.add(n)

    def __len__(self) -> int:
        return len(self.names)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    @staticmethod
    def check(label: object) -> None:
        """Raise ValueError unless `label` is None or a non-empty string."""
        if label is None:
            return
        if not isinstance(label, str):
            raise ValueError(f"label must be a string or None, got {type(label).__name__} {label!r}")
        if not label.strip():
            raise ValueError("label must be a non-empty string")
        check_label_text(label)

    def checked_index(self, label: object, max_labels: int) -> int:
        """Column of a known label (-1 for None or a new one), after checking a new label and that
        there is room for it among `max_labels`. (A known label was checked when it first came,
        and `check` costs 1 us a frame.)"""
        known = self.index(label) if type(label) is str else -1
        if known < 0:
            self.check(label)
            if label is not None and len(self.names) >= max_labels:
                raise ValueError(f"this memory already holds {len(self.names)} distinct labels, its max_labels: "
                                 "a new label is refused (is a frame id or time part of the labels?)")
        return known

    def add(self, name: str) -> int:
        """Column of `name`, creating it on first sight."""
        idx = self._index.get(name)
        if idx is None:
            idx = len(self.names)
            self.names.append(name)
            self._index[name] = idx
        return idx

    def index(self, name: str | None) -> int:
        """Column of a known label; -1 for None or a label never seen."""
        if name is None:
            return -1
        return self._index.get(name, -1)

    def name(self, idx: int) -> str | None:
        return None if idx < 0 else self.names[idx]
