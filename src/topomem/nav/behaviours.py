"""Region behaviours: how the controller drives in each kind of region.

A `BehaviourTable` maps a region label (the semantic winner, `Estimate.region_label`, read each frame)
to a `Behaviour`: in corridors fast, looking far ahead and keeping to the middle between the side
walls the laser sees (wall following on both sides); in offices and other rooms slow, looking
close and keeping a wider berth from obstacles (obstacle avoidance). Labels are matched by
shell-style patterns (`fnmatch`, case-sensitive) in the table's order; the first match wins and
"*" is the default that every table must have.

A user's table is JSON or YAML (`BehaviourTable.load`)::

    behaviours:
      corridor: {speed_mps: 0.5, lookahead_m: 1.0, clearance_m: 0.15, wall_following: true}
      careful:  {speed_mps: 0.25, lookahead_m: 0.6, clearance_m: 0.25, wall_following: false}
    regions:            # label pattern -> behaviour name, first match wins
      "CR*": corridor
      corridor: corridor
      "*": careful
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from fnmatch import fnmatchcase
from pathlib import Path

from topomem.io.untrusted import show

MAX_SPEED_MPS = 1.5
FIELDS = {"speed_mps": "m/s, in (0, 1.5]", "lookahead_m": "m, in [0.2, 3]",
          "clearance_m": "m kept from obstacles beyond the body, in [0, 1]",
          "wall_following": "true or false"}


@dataclass(frozen=True)
class Behaviour:
    """How to drive in a region: top speed, how far ahead to steer, the berth kept from
    obstacles (beyond the body), and whether to keep to the middle between the side walls."""

    name: str
    speed_mps: float
    lookahead_m: float
    clearance_m: float
    wall_following: bool

    def to_dict(self) -> dict:
        return asdict(self)


CORRIDOR = Behaviour("wall-following", speed_mps=0.5, lookahead_m=1.0, clearance_m=0.15, wall_following=True)
CAREFUL = Behaviour("obstacle-avoidance", speed_mps=0.25, lookahead_m=0.6, clearance_m=0.25, wall_following=False)
DOORWAY = Behaviour("doorway", speed_mps=0.2, lookahead_m=0.5, clearance_m=0.1, wall_following=False)

# COLD labels (data README): CR corridor, DW doorway, ST stairs area, PA printer area, offices
# 1PO, 2PO, LO, KT kitchen, CNR conference room, RL robot lab, TR terminal room, TL toilet; each
# run adds a suffix (CR-A). The built-in office: corridor, office-N, kitchen, printer-area,
# meeting-room, toilet.
DEFAULT_RULES = (("corridor", CORRIDOR.name), ("corridor-*", CORRIDOR.name), ("CR", CORRIDOR.name),
                 ("CR-*", CORRIDOR.name), ("DW", DOORWAY.name), ("DW-*", DOORWAY.name), ("*", CAREFUL.name))


class BehaviourTable:
    """Region label -> Behaviour (see the module doc). `rules` are (pattern, behaviour name)
    pairs in order; the last resort is the "*" rule, which every table has."""

    def __init__(self, behaviours: dict[str, Behaviour] | None = None, rules=DEFAULT_RULES):
        behaviours = {b.name: b for b in (CORRIDOR, CAREFUL, DOORWAY)} if behaviours is None else dict(behaviours)
        rules = [(str(p), str(n)) for p, n in rules]
        for p, n in rules:
            if n not in behaviours:
                raise ValueError(f"region {show(p)} names behaviour {show(n)}, which the table does not define "
                                 f"(defined: {', '.join(sorted(behaviours)) or 'none'})")
        if not any(p == "*" for p, _ in rules):
            raise ValueError('a behaviour table needs a default: a region "*" for labels no other pattern matches')
        self.behaviours = behaviours
        self.rules = rules

    def __call__(self, label: str | None) -> Behaviour:
        """The behaviour for a region label (None, an unlabelled region: the default)."""
        if label is not None:
            for p, n in self.rules:
                if fnmatchcase(label, p):
                    return self.behaviours[n]
        return self.behaviours[next(n for p, n in self.rules if p == "*")]

    def to_dict(self) -> dict:
        return {"behaviours": {k: {f: getattr(b, f) for f in FIELDS} for k, b in self.behaviours.items()},
                "regions": dict(self.rules)}

    @classmethod
    def from_dict(cls, data, where: str = "behaviour table") -> "BehaviourTable":
        """A table from {"behaviours": {name: {...}}, "regions": {pattern: name}}; ValueError
        naming the first thing wrong."""
        if not isinstance(data, dict):
            raise ValueError(f"{where}: expected a mapping with 'behaviours' and 'regions', got {type(data).__name__}")
        unknown = set(data) - {"behaviours", "regions"}
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {', '.join(show(k) for k in sorted(map(str, unknown))[:5])}; "
                             "expected 'behaviours' and 'regions'")
        if "regions" not in data:
            raise ValueError(f"{where}: 'regions' is missing: a mapping of label patterns to behaviour names")
        defined = data.get("behaviours") or {}
        if not isinstance(defined, dict):
            raise ValueError(f"{where}: 'behaviours' must map names to {{{', '.join(FIELDS)}}}")
        behaviours = {b.name: b for b in (CORRIDOR, CAREFUL, DOORWAY)}  # the built-ins may be named too
        for name, spec in defined.items():
            behaviours[str(name)] = _behaviour(str(name), spec, where)
        regions = data["regions"]
        if not isinstance(regions, dict) or not regions:
            raise ValueError(f"{where}: 'regions' must be a non-empty mapping of label patterns to behaviour names")
        for p, n in regions.items():
            if not isinstance(n, str):
                raise ValueError(f"{where}: region {show(p)} must name a behaviour (a string), got {show(n)}")
        try:
            return cls(behaviours, list(regions.items()))
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None

    @classmethod
    def load(cls, path: str | Path) -> "BehaviourTable":
        """Read a table from a .json file or a YAML file (any other suffix)."""
        from topomem.io.untrusted import load_tree

        path = Path(path)  # size, depth, aliases and key types bounded (topomem.io.untrusted)
        return cls.from_dict(load_tree(path, "behaviour table"), where=str(path))


def _behaviour(name: str, spec, where: str) -> Behaviour:
    if not isinstance(spec, dict):
        raise ValueError(f"{where}: behaviour {show(name)} must be a mapping of {', '.join(FIELDS)}")
    unknown = set(spec) - set(FIELDS)
    if unknown:
        raise ValueError(f"{where}: behaviour {show(name)} has unknown key(s) "
                         f"{', '.join(show(k) for k in sorted(map(str, unknown))[:5])}; known: {', '.join(FIELDS)}")
    missing = [f for f in FIELDS if f not in spec]
    if missing:
        raise ValueError(f"{where}: behaviour {show(name)} lacks {', '.join(missing)}")
    vals = {}
    for f, lo, hi, lo_open in (("speed_mps", 0.0, MAX_SPEED_MPS, True), ("lookahead_m", 0.2, 3.0, False),
                               ("clearance_m", 0.0, 1.0, False)):
        v = spec[f]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or v > hi or v < lo or (lo_open and v == lo):
            raise ValueError(f"{where}: behaviour {show(name)}: {f} must be {FIELDS[f]}, got {show(v)}")
        vals[f] = float(v)
    if not isinstance(spec["wall_following"], bool):
        raise ValueError(f"{where}: behaviour {show(name)}: wall_following must be true or false, "
                         f"got {show(spec['wall_following'])}")
    return Behaviour(name, wall_following=spec["wall_following"], **vals)
