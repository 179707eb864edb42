"""What the memory says of a frame: `Estimate`, and how it is read off the two layers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Estimate:
    """Where the memory thinks a frame is. Node ids are stable for the life of the node."""

    episodic_node: int  # id of the EPMN winner (a place)
    semantic_node: int  # id of the SMN winner (a region)
    # what room the robot is in: the winning place's own label (V's argmax: the commonest label of
    # the frames it won) where those frames agree on it (MemoryParams.label_margin), else its
    # region's (a place with split or no label counts); None when neither has one. Measured better
    # than the region's alone (docs/lifelong.md): a region straddles room borders, a place far less
    label: str | None
    position: np.ndarray  # the place's stored (x, y), metres
    activity: float  # EPMN winner's activity a_b in (0, 1]
    semantic_activity: float
    inserted: bool  # this frame created the place
    pose: np.ndarray  # the robot's (x, y, heading) in the map frame: the input pose, or the localizer's
    confidence: float  # share of the belief near `pose` (1 when the input is the recorded pose)
    localized: bool  # the memory knows where the robot is; False while it is lost
    region_label: str | None = None  # the SMN winner's label (SPEC 5's SMN accuracy; region behaviours)

    @classmethod
    def _made(cls, fields: dict) -> "Estimate":
        """The memory's own construction, once a frame, of fields it has just made (every field
        given, as a dict the estimate then owns): the same frozen object as `Estimate(**fields)`
        without the frozen dataclass's setattr per field (about 1.4 us of a frame's 50), nor a
        copy of the dict (0.6 us more)."""
        est = object.__new__(cls)
        object.__setattr__(est, "__dict__", fields)
        return est


def estimate_of(layers: tuple, res, sres, inserted: bool, pose: np.ndarray, judged: tuple[float, bool],
                read: tuple | None = None) -> Estimate:
    """The frame's estimate. `layers`: (EPMN, SMN, LabelSet, label_margin); `res`, `sres`: the
    layers' step results (winner slot, activity); `judged`: (confidence, localized); `read`: the
    SMN winner's label column, the EPMN winner's agreed label column (-1 for none) and its
    position, where the compiled frame has already read them."""
    ep, sm, labels, margin = layers
    region_col, own, place_xy = (None, None, None) if read is None else read
    e, s = res.winner, sres.winner
    region = labels.name(sm.label_of(s) if region_col is None else region_col)
    # the place's own label where its frames agree on it; where they are split (a door line
    # through it, a room renamed since) the region decides
    if own is None:
        own = ep.agreed_label(e, margin)
    return Estimate._made({
        "pose": pose,
        "confidence": float(judged[0]),
        "localized": bool(judged[1]),
        "episodic_node": ep.ids_.item(e),
        "semantic_node": sm.ids_.item(s),
        "label": region if own < 0 else labels.name(own),
        "region_label": region,
        "position": ep.positions(e) if place_xy is None else place_xy,  # a new array already
        "activity": res.activity,
        "semantic_activity": sres.activity,
        "inserted": inserted,
    })
