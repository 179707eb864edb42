"""The map as a read-only graph: places named by their stable node id, never by storage slot.

`MapView(memory)` reads the memory's two layers and label set as they are at each call (a view
kept across learning stays current). Each call is one vectorised pass over the map (O(places));
none changes the memory. `Memory`'s graph methods (`place_ids`, `neighbours`, `to_networkx`, ...)
are this class's.
"""

from __future__ import annotations

import math

import networkx as nx
import numpy as np

from topomem.model.checks import check_position
from topomem.model.labels import LabelSet


def finite_xy(x, y) -> tuple[float, float]:
    for name, v in (("x", x), ("y", y)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
            raise ValueError(f"{name} must be a finite number of metres, got {v!r}")
    return float(x), float(y)


class MapView:
    """Read-only queries on a memory's map (see the module doc)."""

    def __init__(self, memory):
        self.memory = memory

    @property
    def episodic(self):
        return self.memory.episodic

    @property
    def semantic(self):
        return self.memory.semantic

    @property
    def labels(self) -> LabelSet:
        return self.memory.labels_

    @property
    def params(self):
        return self.memory.params

    def regions(self) -> dict[int, int]:
        """EPMN node id -> SMN node id of the region whose weight is nearest the place's weight."""
        ep, sm = self.episodic, self.semantic
        if ep is None:
            return {}
        live = ep.live_slots()
        reg = sm.regions_of(ep.weights_[live])
        return {int(ep.ids_[a]): int(sm.ids_[b]) for a, b in zip(live, reg)}

    def slot(self, place_id) -> int:
        if isinstance(place_id, bool) or not isinstance(place_id, (int, np.integer)):
            raise ValueError(f"a place id is an integer, got {type(place_id).__name__} {place_id!r}")
        if self.episodic is None or int(place_id) not in self.episodic.id_to_slot_:
            raise KeyError(f"no place with id {place_id} in this memory")
        return self.episodic.id_to_slot_[int(place_id)]

    def place_ids(self) -> np.ndarray:
        """Ids of the live places (EPMN nodes), ascending. Empty (int64) before the first frame."""
        ep = self.episodic
        if ep is None:
            return np.zeros(0, dtype=np.int64)
        return np.sort(ep.ids_[ep.live_slots()].astype(np.int64))

    def place_positions(self, place_ids=None) -> np.ndarray:
        """Stored (x, y) in metres, map frame, of the given places (default: all, in `place_ids()`
        order), as an N x 2 array. Loop closure moves them; read them again after learning."""
        ep = self.episodic
        if place_ids is None:
            if ep is None:
                return np.zeros((0, 2))
            live = ep.live_slots()
            slots = live[np.argsort(ep.ids_[live], kind="stable")]
        else:
            ids = np.asarray(place_ids).reshape(-1)
            if ids.size == 0:
                return np.zeros((0, 2))
            slots = np.array([self.slot(i) for i in ids.tolist()], dtype=np.int64)
        return ep.positions(slots).copy()

    def place_position(self, place_id: int) -> np.ndarray:
        """Stored (x, y) in metres of one place. KeyError for an id that is not (or no longer) a place."""
        return self.episodic.positions(self.slot(place_id)).copy()

    def place_label(self, place_id: int) -> str | None:
        """The place's own label: the most frequent label of the frames it won (argmax of its row
        of the label counts V), None when none of them was labelled. For the label of the region
        the place lies in, use `region_label`."""
        return self.labels.name(self.episodic.label_of(self.slot(place_id)))

    def region_label(self, place_id: int) -> str | None:
        """The label of the place's region: the SMN node nearest the place's weight
        (`regions()`), None when that region has no label."""
        slot = self.slot(place_id)
        sm = self.semantic
        region = sm.regions_of(self.episodic.weights_[[slot]])[0]
        return self.labels.name(sm.label_of(int(region)))

    def neighbours(self, place_id: int) -> list[int]:
        """Ids of the places joined to `place_id` by a GWR edge or by a link the robot drove in
        either direction, ascending. Temporal counts alone (Eq. 12) do not join places: a
        transition recorded without a drivable action (after `relocalize`) is no route."""
        ep = self.episodic
        s = self.slot(place_id)
        slots = set(ep.edges_.get(s, ())) | ep.links_from_.get(s, set()) | ep.links_to_.get(s, set())
        slots.discard(s)
        return sorted(int(ep.ids_[n]) for n in slots)

    def edges(self) -> np.ndarray:
        """The GWR edges as an E x 2 array of place ids (a < b per row, rows sorted)."""
        ep = self.episodic
        if ep is None:
            return np.zeros((0, 2), dtype=np.int64)
        ids = ep.ids_
        pairs = [(int(ids[a]), int(ids[b])) for a, row in ep.edges_.items() for b in row]
        arr = np.array([p for p in pairs if p[0] < p[1]], dtype=np.int64).reshape(-1, 2)
        return arr[np.lexsort((arr[:, 1], arr[:, 0]))]

    def links(self) -> np.ndarray:
        """The driven (procedural) links as an L x 2 array of directed place-id pairs
        (from, to), rows sorted. `link(a, b)` gives each one's action."""
        ep = self.episodic
        if ep is None:
            return np.zeros((0, 2), dtype=np.int64)
        ids = ep.ids_
        arr = np.array([(int(ids[m]), int(ids[n])) for m, n in ep.links_], dtype=np.int64).reshape(-1, 2)
        return arr[np.lexsort((arr[:, 1], arr[:, 0]))]

    def link(self, a: int, b: int) -> dict[str, float] | None:
        """The mean action of the robot's drives from place `a` to place `b`, None if it never
        drove a -> b (the way back b -> a is a separate link). Keys: distance_m (odometer, from the
        frame that entered a to the first frame at b), duration_s, speed_mps, dx_m and dy_m (the
        motion in the robot frame of the pose entering a: x ahead, y to the left), turn_rad
        (heading change, a circular mean) and count (drives averaged). Enough to drive a -> b
        again by playback: the links along a route compose to the route's drive."""
        sa, sb = self.slot(a), self.slot(b)
        return self.episodic.link_action(sa, sb)

    def places_of(self, label: str, by: str = "region") -> np.ndarray:
        """Ids of the places that carry `label`, ascending; empty when none does (or the label was
        never seen). by="region" (default): the places whose region (the SMN winner of the
        place's weight, as in `regions()`) has that label: the semantic map decides, so a place
        whose own frames were unlabelled still belongs to the kitchen it lies in. by="place":
        the places whose own label (`place_label`) is that label."""
        LabelSet.check(label)
        if label is None:
            raise ValueError("label must be a string, got None")
        if by not in ("region", "place"):
            raise ValueError(f"by must be 'region' or 'place', got {by!r}")
        ep, sm = self.episodic, self.semantic
        col = self.labels.index(label)
        if ep is None or col < 0:
            return np.zeros(0, dtype=np.int64)
        live = ep.live_slots()
        if by == "place":
            labs = ep.labels_of(live)
        else:
            labs = sm.labels_of(sm.regions_of(ep.weights_[live]))
        return np.sort(ep.ids_[live[labs == col]].astype(np.int64))

    def nearest_place(self, x: float, y: float) -> int:
        """Id of the place whose stored position is nearest (x, y) metres (map frame); ties go
        to the lowest id. ValueError on an empty memory or a non-finite position."""
        p = np.array(finite_xy(x, y))
        check_position(p)
        ep = self.episodic
        if ep is None or ep.n_nodes == 0:
            raise ValueError("this memory is empty: it has no places")
        live = ep.live_slots()
        d2 = ep.sq_distances(p)[live]
        ids = ep.ids_[live]
        best = np.flatnonzero(d2 == d2.min())
        return int(ids[best].min())

    def last_place(self) -> int | None:
        """Id of the place the memory last recognized (the last frame's EPMN winner), None when
        there is none (an empty memory, after `reset_context`, or when that place was pruned)."""
        ep = self.episodic
        if ep is None or ep.prev_winner_ < 0 or not ep.alive_[ep.prev_winner_]:
            return None
        return int(ep.ids_[ep.prev_winner_])

    def to_networkx(self, layer: str = "episodic") -> nx.DiGraph | nx.Graph:
        """The map as a graph keyed by node id.

        episodic: a DiGraph. Nodes carry x, y (m), label, regularity, region (SMN id). Each GWR edge
        appears both ways with `age`; directed links also carry `transitions` (P count) and, where
        the robot drove them, the mean action (turn_rad, distance_m, duration_s, speed_mps, dx_m, dy_m).
        semantic: a Graph of regions with x, y of their weight, label, regularity; edges with age.
        """
        if layer not in ("episodic", "semantic"):
            raise ValueError(f"layer must be 'episodic' or 'semantic', got {layer!r}")
        if self.episodic is None:
            return nx.DiGraph() if layer == "episodic" else nx.Graph()
        if layer == "semantic":
            return self.semantic_graph()
        ep = self.episodic
        g = nx.DiGraph(layer="episodic")
        regions = self.regions()
        live = ep.live_slots()
        pos = ep.positions(live)
        labs = ep.labels_of(live)
        for s, (x, y), lab in zip(live.tolist(), pos.tolist(), labs.tolist()):
            nid = int(ep.ids_[s])
            g.add_node(nid, x=x, y=y, label=self.labels.name(lab), regularity=float(ep.regularity_[s]),
                       region=regions[nid])
        ids = ep.ids_
        for a, row in ep.edges_.items():
            for b, age in row.items():
                g.add_edge(int(ids[a]), int(ids[b]), age=age, transitions=0.0)
        for m, row in ep.next_.items():
            for n, c in row.items():
                u, v = int(ids[m]), int(ids[n])
                if not g.has_edge(u, v):
                    g.add_edge(u, v, age=None)
                g[u][v]["transitions"] = c
        for (m, n) in ep.links_:
            g[int(ids[m])][int(ids[n])].update(ep.link_action(m, n))
        return g

    def semantic_graph(self) -> nx.Graph:
        sm = self.semantic
        g = nx.Graph(layer="semantic")
        live = sm.live_slots()
        nf = self.episodic.n_features
        pos = sm.weights_[live, nf : nf + 2] * self.params.position_scale_m
        for s, (x, y), lab in zip(live.tolist(), pos.tolist(), sm.labels_of(live).tolist()):
            g.add_node(int(sm.ids_[s]), x=x, y=y, label=self.labels.name(lab),
                       regularity=float(sm.regularity_[s]))
        for a, row in sm.edges_.items():
            for b, age in row.items():
                g.add_edge(int(sm.ids_[a]), int(sm.ids_[b]), age=age)
        return g


class MapReads:
    """The graph read methods of `Memory`, each `MapView(memory)`'s of the same name (a view is
    made per call, so each reads the memory as it is then)."""

    @property
    def view(self) -> MapView:
        """The map as a read-only graph (`MapView`): places by id, their positions, labels and
        regions, edges, driven links, and `to_networkx`."""
        return MapView(self)

    def regions(self) -> dict[int, int]:
        """EPMN node id -> SMN node id of the place's region. See `MapView.regions`."""
        return MapView(self).regions()

    def place_ids(self) -> np.ndarray:
        """Ids of the live places, ascending. See `MapView.place_ids`."""
        return MapView(self).place_ids()

    def place_positions(self, place_ids=None) -> np.ndarray:
        """Stored (x, y) in metres of the given places (default: all). See `MapView.place_positions`."""
        return MapView(self).place_positions(place_ids)

    def place_position(self, place_id: int) -> np.ndarray:
        """Stored (x, y) in metres of one place. See `MapView.place_position`."""
        return MapView(self).place_position(place_id)

    def place_label(self, place_id: int) -> str | None:
        """The place's own label. See `MapView.place_label`."""
        return MapView(self).place_label(place_id)

    def region_label(self, place_id: int) -> str | None:
        """The label of the place's region. See `MapView.region_label`."""
        return MapView(self).region_label(place_id)

    def neighbours(self, place_id: int) -> list[int]:
        """Ids of the places joined to `place_id` by an edge or a driven link. See `MapView.neighbours`."""
        return MapView(self).neighbours(place_id)

    def edges(self) -> np.ndarray:
        """The GWR edges as an E x 2 array of place ids. See `MapView.edges`."""
        return MapView(self).edges()

    def links(self) -> np.ndarray:
        """The driven links as an L x 2 array of directed place-id pairs. See `MapView.links`."""
        return MapView(self).links()

    def link(self, a: int, b: int) -> dict[str, float] | None:
        """The mean action of the drives from place `a` to place `b`. See `MapView.link`."""
        return MapView(self).link(a, b)

    def places_of(self, label: str, by: str = "region") -> np.ndarray:
        """Ids of the places that carry `label`. See `MapView.places_of`."""
        return MapView(self).places_of(label, by)

    def nearest_place(self, x: float, y: float) -> int:
        """Id of the place nearest (x, y) metres. See `MapView.nearest_place`."""
        return MapView(self).nearest_place(x, y)

    def last_place(self) -> int | None:
        """Id of the place the memory last recognized. See `MapView.last_place`."""
        return MapView(self).last_place()

    def to_networkx(self, layer: str = "episodic") -> nx.DiGraph | nx.Graph:
        """The map as a graph keyed by node id. See `MapView.to_networkx`."""
        return MapView(self).to_networkx(layer)
