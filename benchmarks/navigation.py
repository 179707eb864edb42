"""What the planner's choices cost on a learned map: `python benchmarks/navigation.py [--laps N]`.

Maps the built-in office (recorded pose) and reports, for docs/navigation.md:
- how a driven link's odometer distance compares with the straight line between its places;
- how many of the GWR edges were never driven, and how many of those (and of the driven ones)
  cross a wall of the occupancy grid (sampled every 2 cm along the segment);
- for seeded random pairs of places, per undriven penalty: routes found, mean length, the share
  of routes with a step that crosses a wall, and the share of steps that were never driven.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from topomem import Memory
from topomem.io.datasets import open_source
from topomem.eval.metrics import Featurizer, learn_pass
from topomem.nav import place_graph, plan


def crosses_wall(world, a, b, step=0.02) -> bool:
    n = max(2, int(math.ceil(np.linalg.norm(b - a) / step)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return not bool(np.all(world.is_free(a + t * (b - a))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laps", type=int, default=1)
    ap.add_argument("--pairs", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    source = open_source(f"sim:office:laps={args.laps}", seed=args.seed)
    mem = Memory(seed=args.seed)
    learn_pass(mem, source, Featurizer("auto", seed=mem.seed))
    world = source.world
    g = place_graph(mem, 1.5)
    ratios = [mem.link(a, b)["distance_m"] / max(float(np.linalg.norm(mem.place_position(a) - mem.place_position(b))),
                                                 1e-9) for a, b in mem.links().tolist()]
    edges = [(a, b, d) for a, b, d in g.edges(data=True)]
    walls = {True: 0, False: 0}
    count = {True: 0, False: 0}
    for a, b, d in edges:
        count[d["driven"]] += 1
        walls[d["driven"]] += crosses_wall(world, mem.place_position(a), mem.place_position(b))
    rng = np.random.default_rng(args.seed)
    ids = mem.place_ids()
    pairs = [tuple(int(v) for v in rng.choice(ids, 2, replace=False)) for _ in range(args.pairs)]
    rows = []
    for pen in (1.0, 1.5, 2.0, 3.0, math.inf):
        found, lengths, bad, undriven, steps = 0, [], 0, 0, 0
        for s, t in pairs:
            p = plan(mem, t, start=s, undriven_penalty=pen)
            if not p.ok:
                continue
            found += 1
            lengths.append(p.length_m)
            bad += any(crosses_wall(world, mem.place_position(a["from"]), mem.place_position(a["to"]))
                       for a in p.actions)
            undriven += sum(not a["driven"] for a in p.actions)
            steps += len(p.actions)
        rows.append({"penalty": pen, "found": found / len(pairs), "mean_length_m": float(np.mean(lengths)),
                     "routes_crossing_a_wall": bad / max(found, 1), "undriven_steps": undriven / max(steps, 1)})
    out = {
        "frames": source.n_frames, "places": int(ids.size), "links": int(len(ratios)),
        "link_distance_over_straight_median": float(np.median(ratios)),
        "link_distance_over_straight_p10_p90": [float(v) for v in np.percentile(ratios, [10, 90])],
        "edges_driven": count[True], "edges_undriven": count[False],
        "driven_edges_crossing_a_wall": walls[True], "undriven_edges_crossing_a_wall": walls[False],
        "routes": rows,
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"sim:office laps={args.laps}: {out['frames']} frames, {out['places']} places, {out['links']} driven links")
    print(f"link odometer distance / straight line: median {out['link_distance_over_straight_median']:.3f}, "
          f"p10-p90 {out['link_distance_over_straight_p10_p90'][0]:.3f}-{out['link_distance_over_straight_p10_p90'][1]:.3f}")
    print(f"place-graph edges: {count[True]} driven ({walls[True]} cross a wall), "
          f"{count[False]} never driven ({walls[False]} cross a wall)")
    print("| undriven penalty | routes found | mean length (m) | routes with a step through a wall | steps never driven |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['penalty']:g} | {100 * r['found']:.0f} % | {r['mean_length_m']:.2f} | "
              f"{100 * r['routes_crossing_a_wall']:.1f} % | {100 * r['undriven_steps']:.1f} % |")


if __name__ == "__main__":
    main()
