"""The two layers wired together: observe a frame, localize, replay, prune, save and load."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import networkx as nx
import numpy as np

from . import threads
from .episodic import EpisodicLayer
from .labels import LabelSet
from .params import MemoryParams
from .semantic import SemanticLayer


@dataclass(frozen=True)
class Estimate:
    """Where the memory thinks a frame is. Node ids are stable for the life of the node."""

    episodic_node: int  # id of the EPMN winner (a place)
    semantic_node: int  # id of the SMN winner (a region)
    label: str | None  # the region's label, None if it has none yet
    position: np.ndarray  # the place's stored (x, y), metres
    activity: float  # EPMN winner's activity a_b in (0, 1]
    semantic_activity: float
    inserted: bool  # this frame created the place


class Memory:
    """Lifelong topological memory of places (EPMN) and labelled regions (SMN).

    Feed frames with `observe` (learning) or `localize` (no learning). Parameters are fixed at
    construction; learned state carries a trailing underscore.
    """

    def __init__(self, params: MemoryParams | None = None, seed: int = 0):
        params = MemoryParams() if params is None else params
        if not isinstance(params, MemoryParams):
            raise ValueError(f"params must be a MemoryParams, got {type(params).__name__}")
        params.validate()
        if not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        self.params = params
        self.seed = int(seed)
        self.rng_ = np.random.Generator(np.random.PCG64(self.seed))
        self.labels_ = LabelSet()
        self.episodic: EpisodicLayer | None = None
        self.semantic: SemanticLayer | None = None
        self.n_frames_ = 0
        self.recent_: list[int] = []  # EPMN winners of the current mini-batch (slots)
        self.pending_: list[list[int]] = []  # replay sequences owed, as EPMN node ids, oldest first
        self.last_time_: float | None = None
        self.last_position_: np.ndarray | None = None
        self.last_heading_ = 0.0

    # ------------------------------------------------------------ input checks
    @property
    def n_features(self) -> int | None:
        return None if self.episodic is None else self.episodic.n_features

    def _check_frame(self, features, position, heading, time):
        try:
            f = np.asarray(features, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"features must be a 1-D array of numbers, got {type(features).__name__}") from None
        if f.ndim != 1 or f.size == 0:
            raise ValueError(f"features must be a non-empty 1-D array, got shape {f.shape}")
        if self.n_features is not None and f.size != self.n_features:
            raise ValueError(f"features have length {f.size}, this memory was built on length {self.n_features}")
        if not np.all(np.isfinite(f)):
            raise ValueError("features contain NaN or inf")
        try:
            p = np.asarray(position, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"position must be two numbers (x, y) in metres, got {position!r}") from None
        if p.shape != (2,):
            raise ValueError(f"position must be two numbers (x, y) in metres, got shape {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError("position contains NaN or inf")
        for name, v in (("heading", heading), ("time", time)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not math.isfinite(v)):
                raise ValueError(f"{name} must be a finite number or None, got {v!r}")
        norm = float(np.linalg.norm(f))
        if norm > 0:
            f = f / norm
        return f, p

    def _build(self, n_features: int) -> None:
        p = self.params
        self.episodic = EpisodicLayer(p.episodic, n_features, p.position_scale_m)
        sem_dim = n_features + 2
        sem_ctx = {"all": sem_dim, "features": n_features, "none": 0}[p.semantic.context]
        self.semantic = SemanticLayer(p.semantic, sem_dim, sem_ctx, low_dims=n_features)
        self.episodic.threads = self.semantic.threads = threads.resolve(p.threads)

    # ------------------------------------------------------------ frames
    def observe(self, features, position, heading=None, label=None, time=None) -> Estimate:
        """Learn one frame: features (any length, scaled to unit norm), position (x, y) metres,
        heading radians, label a place name, time seconds. Returns the estimate for this frame."""
        f, p = self._check_frame(features, position, heading, time)
        LabelSet.check(label)
        if self.episodic is None:
            self._build(f.size)
        ep, sm = self.episodic, self.semantic
        z = -1
        if label is not None:
            z = self.labels_.add(label)
            ep.ensure_label_columns(z + 1)
            sm.ensure_label_columns(z + 1)
        t = self._frame_time(time)
        h = self._frame_heading(p, heading)
        prev = ep.prev_winner_
        res = ep.step(ep.encode(f, p), z)
        ep.record_motion(prev, res.winner, float(p[0]), float(p[1]), h, t)
        sres = sm.step(ep.weights_[res.winner].copy(), z)
        self.n_frames_ += 1
        self.last_time_, self.last_position_, self.last_heading_ = t, p, h
        self.recent_.append(res.winner)
        est = self._estimate(res.winner, res.activity, sres.winner, sres.activity, res.inserted)
        if self.pending_:
            self._replay_some(self._replay_quota())
        if self.n_frames_ % self.params.batch_size == 0:
            self._queue_replay()
            if self.params.replay_budget < 0:
                self._replay_some(None)
            self.prune()
        return est

    def localize(self, features, position, heading=None) -> Estimate:
        """The estimate for a frame without learning; the recurrent context keeps running."""
        if self.episodic is None or self.episodic.n_nodes == 0:
            raise ValueError("this memory is empty: observe frames before localizing")
        f, p = self._check_frame(features, position, heading, None)
        ep, sm = self.episodic, self.semantic
        res = ep.step(ep.encode(f, p), learn=False)
        sres = sm.step(ep.weights_[res.winner].copy(), learn=False)
        return self._estimate(res.winner, res.activity, sres.winner, sres.activity, False)

    def reset_context(self) -> None:
        """Start the recurrence afresh (C = 0, every K = 1), as for a new run."""
        if self.episodic is not None:
            self.episodic.reset_context()
            self.semantic.reset_context()
            self.episodic.break_motion()
        self.last_position_ = None
        self.last_time_ = None

    def _frame_time(self, time) -> float:
        if time is not None:
            return float(time)
        if self.last_time_ is None:
            return 0.0
        return self.last_time_ + self.params.frame_interval_s

    def _frame_heading(self, p: np.ndarray, heading) -> float:
        if heading is not None:
            return float(heading)
        # No compass: take the direction of motion, and keep the last one while standing still.
        if self.last_position_ is not None:
            d = p - self.last_position_
            if math.hypot(d[0], d[1]) > 1e-3:
                return math.atan2(d[1], d[0])
        return self.last_heading_

    def _estimate(self, e: int, ea: float, s: int, sa: float, inserted: bool) -> Estimate:
        ep, sm = self.episodic, self.semantic
        return Estimate(
            episodic_node=int(ep.ids_[e]),
            semantic_node=int(sm.ids_[s]),
            label=self.labels_.name(sm.label_of(s)),
            position=ep.positions(e).copy(),
            activity=ea,
            semantic_activity=sa,
            inserted=inserted,
        )

    # ------------------------------------------------------------ consolidation
    def replay_starts(self) -> list[int]:
        """EPMN slots whose sequences the next replay feeds, by the configured schedule."""
        ep = self.episodic
        if ep is None or self.params.replay == "off":
            return []
        live = ep.live_slots()
        if self.params.replay == "paper":
            return [int(s) for s in live]
        starts = list(dict.fromkeys(s for s in self.recent_ if ep.alive_[s]))
        k = min(self.params.replay_random, live.size)
        if k:
            starts += [int(s) for s in self.rng_.choice(live, size=k, replace=False)]
        return starts

    def replay(self) -> int:
        """Eq. 17-18: feed remembered sequences to both layers (learning on, insertion off): what
        earlier mini-batches still owe, then the current one's. Call it when the input stops.
        The live recurrent state is restored afterwards. Returns the number of inputs replayed."""
        if self.episodic is None:
            return 0
        self._queue_replay()
        return self._replay_some(None)

    def _queue_replay(self) -> None:
        """Owe the replay of the mini-batch that just ended: its sequences join `pending_`."""
        ep = self.episodic
        starts = self.replay_starts()
        self.recent_ = []
        ids = ep.ids_
        self.pending_ += [[int(ids[u]) for u in ep.replay_sequence(s, self.params.replay_depth)] for s in starts]

    def _replay_quota(self) -> int | None:
        """Replay inputs for this frame: what is owed spread over the frames left in this mini-batch
        (all of it on its last frame), capped at replay_budget when that is > 0."""
        done = self.n_frames_ % self.params.batch_size  # frames of this mini-batch so far, this one included
        if done == 0:  # the mini-batch ends on this frame
            return None
        left = self.params.batch_size - done + 1
        owed = sum(len(seq) for seq in self.pending_)
        quota = -(-owed // left)
        budget = self.params.replay_budget
        return min(quota, budget) if budget > 0 else quota

    def _replay_some(self, budget: int | None) -> int:
        """Feed whole pending sequences, oldest first, up to `budget` inputs (at least one sequence;
        None: all). Nodes pruned since a sequence was queued are skipped. Returns inputs fed."""
        ep, sm = self.episodic, self.semantic
        if not self.pending_:
            return 0
        # the live recurrent state; replay may add regions, so restore into the prefix only
        saved = [(layer, layer.kernel_[: layer.high_].copy(), layer.prev_winner_) for layer in (ep, sm)]
        fed = 0
        while self.pending_ and (budget is None or fed == 0 or fed + len(self.pending_[0]) <= budget):
            seq = [ep.id_to_slot_.get(i) for i in self.pending_.pop(0)]
            ep.reset_context()
            sm.reset_context()
            for u in seq:
                if u is None:
                    continue
                z = ep.label_of(u)
                res = ep.step(ep.weights_[u].copy(), z, insert=False, temporal=False)
                sm.step(ep.weights_[res.winner].copy(), z, insert=self.params.replay_semantic_insertion, temporal=False)
                fed += 1
        for layer, kernel, prev in saved:
            layer.kernel_[: kernel.size] = kernel
            layer.prev_winner_ = prev
        return fed

    def prune(self) -> tuple[list[int], list[int]]:
        """Eq. 11 in both layers. Returns the removed (episodic ids, semantic ids)."""
        if self.episodic is None:
            return [], []
        e = self.episodic.prune() if self.params.episodic.prune else []
        s = self.semantic.prune() if self.params.semantic.prune else []
        return e, s

    # ------------------------------------------------------------ queries
    def label_names(self) -> list[str]:
        return list(self.labels_.names)

    def regions(self) -> dict[int, int]:
        """EPMN node id -> SMN node id of the region whose weight is nearest the place's weight."""
        ep, sm = self.episodic, self.semantic
        if ep is None:
            return {}
        live = ep.live_slots()
        reg = sm.regions_of(ep.weights_[live])
        return {int(ep.ids_[a]): int(sm.ids_[b]) for a, b in zip(live, reg)}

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
            return self._semantic_graph()
        ep = self.episodic
        g = nx.DiGraph(layer="episodic")
        regions = self.regions()
        live = ep.live_slots()
        pos = ep.positions(live)
        labs = ep.labels_of(live)
        for s, (x, y), lab in zip(live.tolist(), pos.tolist(), labs.tolist()):
            nid = int(ep.ids_[s])
            g.add_node(nid, x=x, y=y, label=self.labels_.name(lab), regularity=float(ep.regularity_[s]),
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

    def _semantic_graph(self) -> nx.Graph:
        sm = self.semantic
        g = nx.Graph(layer="semantic")
        live = sm.live_slots()
        nf = self.episodic.n_features
        pos = sm.weights_[live, nf : nf + 2] * self.params.position_scale_m
        for s, (x, y), lab in zip(live.tolist(), pos.tolist(), sm.labels_of(live).tolist()):
            g.add_node(int(sm.ids_[s]), x=x, y=y, label=self.labels_.name(lab),
                       regularity=float(sm.regularity_[s]))
        for a, row in sm.edges_.items():
            for b, age in row.items():
                g.add_edge(int(sm.ids_[a]), int(sm.ids_[b]), age=age)
        return g

    # ------------------------------------------------------------ files
    def save(self, path: str | Path) -> None:
        """Write the whole memory to one SQLite map file, atomically."""
        from .store import save_memory

        save_memory(self, Path(path))

    @classmethod
    def load(cls, path: str | Path) -> "Memory":
        """Read a map file written by `save`; continuing it equals an uninterrupted run."""
        from .store import load_memory

        return load_memory(Path(path))

    def check_consistency(self) -> None:
        if self.episodic is not None:
            self.episodic.check_consistency()
            self.semantic.check_consistency()
