"""Parameters of the two memory layers, in one place, with the paper's defaults (SPEC Table 2).

Every parameter lives in a frozen dataclass; `validate()` names the first bad value. Parameters are
saved with every map and every result (`to_dict` / `from_dict`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

CONTEXT_MODES = ("all", "features", "none")
REPLAY_SCHEDULES = ("recent", "paper", "off")


@dataclass(frozen=True)
class LayerParams:
    """One I-RKM layer (SPEC section 1). Units: distances in the layer's input space."""

    alpha1: float = 0.5  # weight of the input distance
    alpha2: float = 0.5  # weight of the context distance
    beta: float = 0.7  # Gamma-memory mix of the previous winner's weight and context
    sigma_i2: float = 1.1  # input bandwidth sigma_i^2 of the SE kernel
    sigma2: float = 1.4  # recursion bandwidth sigma^2; > 1 so the recursion forgets
    rho_a: float = 0.75  # activity threshold for insertion
    rho_r: float = 0.1  # regularity threshold for insertion
    gamma_b: float = 0.2  # learning rate of the winner
    gamma_n: float = 0.001  # learning rate of its neighbours
    tau_b: float = 0.5  # habituation rate of the winner
    tau_n: float = 0.1  # habituation rate of its neighbours
    lam: float = 1.05  # habituation lambda; fixed point of r is 1 - 1/lam
    a_max: int = 100  # edges older than this are removed
    psi: float = 0.001  # SMN: extra rate factor when the winner's label is right (Eq. 16)
    phi_plus: float = 1.0  # label count reward (Eq. 19)
    phi_minus: float = 0.1  # label count penalty for the other labels, clamped at 0
    r_e: float = 0.001  # Table 2 lists it without a use; kept for the record, unused
    context: str = "features"  # which input dims the Gamma context carries: all, features, none
    prune: bool = True  # Eq. 11 node removal after every mini-batch

    def validate(self) -> None:
        positive = ("sigma_i2", "sigma2", "lam")
        unit = ("alpha1", "alpha2", "beta", "rho_a", "gamma_b", "gamma_n", "tau_b", "tau_n", "psi")
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"LayerParams.{name} must be a positive finite number, got {v!r}")
        for name in unit + ("rho_r", "phi_plus", "phi_minus", "r_e"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"LayerParams.{name} must be a finite number >= 0, got {v!r}")
        for name in unit:
            if getattr(self, name) > 1:
                raise ValueError(f"LayerParams.{name} must lie in [0, 1], got {getattr(self, name)!r}")
        if self.lam <= 1:
            raise ValueError(f"LayerParams.lam must be > 1 so that regularity has a fixed point in (0, 1), got {self.lam!r}")
        for name in ("tau_b", "tau_n"):
            if getattr(self, name) * self.lam > 1:
                raise ValueError(f"LayerParams.{name} * lam must be <= 1 or regularity overshoots below its fixed point")
        if not isinstance(self.a_max, int) or self.a_max < 1:
            raise ValueError(f"LayerParams.a_max must be an integer >= 1, got {self.a_max!r}")
        if self.context not in CONTEXT_MODES:
            raise ValueError(f"LayerParams.context must be one of {CONTEXT_MODES}, got {self.context!r}")


# Measured defaults (docs/model-choices.md). Table 2 needs 4 wins before a node may spawn another,
# too slow for 0.1 m at 5 cm per frame; sigma2 = 1.4 makes even a perfect map insert forever once
# frames lie further apart than about l_p, because the recursion remembers the previous mismatch.
_EPISODIC_DEFAULT = dict(rho_a=0.7, rho_r=0.3, tau_b=0.9, sigma2=5.0, context="none")
_SEMANTIC_DEFAULT = dict(rho_r=0.3, tau_b=0.9, sigma2=5.0, context="none")


@dataclass(frozen=True)
class MemoryParams:
    """Both layers and how frames are encoded and replayed (SPEC sections 2 and 3)."""

    episodic: LayerParams = field(default_factory=lambda: LayerParams(**_EPISODIC_DEFAULT))
    semantic: LayerParams = field(default_factory=lambda: LayerParams(**_SEMANTIC_DEFAULT))
    position_scale_m: float = 0.15  # l_p: metres of position offset that cost one unit of distance
    batch_size: int = 10  # frames per mini-batch (replay and pruning after each)
    replay: str = "recent"  # recent: bounded, from the last batch's winners; paper: every node; off
    replay_depth: int = 3  # K: steps after the start node
    replay_random: int = 10  # recent schedule: extra start nodes drawn with the seeded RNG (measured)
    replay_semantic_insertion: bool = True  # replay may add regions to the SMN (label-gated; measured)
    frame_interval_s: float = 0.2  # assumed time between frames when observe() gets no time
    # Replay inputs per observe: 0 spreads what a mini-batch owes evenly over the next mini-batch;
    # k > 0 caps it at k (whole sequences, at least one); -1 replays all of it on the frame that
    # ends the mini-batch (the schedule of topomem 0.1). Whatever is left is done by replay().
    replay_budget: int = 0
    # BLAS threads the memory may use outside its compiled step; 0: TOPOMEM_THREADS, else 1
    threads: int = 0

    @classmethod
    def paper(cls) -> "MemoryParams":
        """Table 2 as written, context over the whole input, replay from every node."""
        return cls(
            episodic=LayerParams(context="all"),
            semantic=LayerParams(context="all"),
            position_scale_m=0.2,
            replay="paper",
            replay_semantic_insertion=False,
        )

    def validate(self) -> None:
        self.episodic.validate()
        self.semantic.validate()
        if not (math.isfinite(self.position_scale_m) and self.position_scale_m > 0):
            raise ValueError(f"MemoryParams.position_scale_m must be > 0 metres, got {self.position_scale_m!r}")
        if not isinstance(self.batch_size, int) or self.batch_size < 1:
            raise ValueError(f"MemoryParams.batch_size must be an integer >= 1, got {self.batch_size!r}")
        if self.replay not in REPLAY_SCHEDULES:
            raise ValueError(f"MemoryParams.replay must be one of {REPLAY_SCHEDULES}, got {self.replay!r}")
        for name in ("replay_depth", "replay_random"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise ValueError(f"MemoryParams.{name} must be an integer >= 0, got {v!r}")
        if not isinstance(self.replay_budget, int) or isinstance(self.replay_budget, bool) or self.replay_budget < -1:
            raise ValueError(f"MemoryParams.replay_budget must be an integer >= -1, got {self.replay_budget!r}")
        if not isinstance(self.threads, int) or isinstance(self.threads, bool) or self.threads < 0:
            raise ValueError(f"MemoryParams.threads must be an integer >= 0 (0: TOPOMEM_THREADS, else 1), got {self.threads!r}")
        if not (math.isfinite(self.frame_interval_s) and self.frame_interval_s > 0):
            raise ValueError(f"MemoryParams.frame_interval_s must be > 0 seconds, got {self.frame_interval_s!r}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "MemoryParams":
        d = dict(d)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown memory parameter(s): {sorted(unknown)}")
        layer_fields = {f.name for f in dataclasses.fields(LayerParams)}
        for key in ("episodic", "semantic"):
            if key in d:
                sub = dict(d[key])
                bad = set(sub) - layer_fields
                if bad:
                    raise ValueError(f"unknown {key} layer parameter(s): {sorted(bad)}")
                base = getattr(cls(), key)
                d[key] = dataclasses.replace(base, **sub)
        return cls(**d)
