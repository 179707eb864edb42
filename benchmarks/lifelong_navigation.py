"""Navigation on the map the robot keeps while its building changes (issue 11: "Navigation, where
it has landed, routes around the closed door").

Run: python benchmarks/lifelong_navigation.py [--laps 4] [--change-at 2] [--tasks 6]
     [--odometry-noise 0] [--seed 0] [--json]

The lifelong runner (`topomem.lifelong.Lifelong`, camera features, forgetting on) tours the
built-in office; after lap `change-at` the office's one-door room has its doorway walled up and a
new doorway opened at the other end of the same wall (`topomem.sim.changes.office_change`). Three
memories of that run then drive closed loop (`topomem.nav.bench.run_task`) in the *changed*
office, with the same seeded tasks: a start on the corridor side, the goal the changed room, and
back out of it to another room.

  before   the memory at the end of lap `change-at`: it has never seen the change
  met      the memory one lap later: it drove into the new wall once (blocked links) and on
  last     the memory at the end of the run

Per memory: tasks that ended inside the right room (ground truth, scoring only), how many of the
planned routes cross the walled-up doorway, replans the laser forced ("blocked"), and driven
metres against the shortest path. The goal label is the room's label in that memory (the room is
`new-room` from the change on; the memory before it knows it by its old label).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import time

import numpy as np

from topomem.lifelong import Lifelong
from topomem.metrics import Featurizer
from topomem.nav.bench import LearnedWorld, Task, run_task, shortest_path_m
from topomem.sim.changes import distance_to_segment, office_change
from topomem.sim.office import build_office


def crosses(route: np.ndarray, seg, tol_m: float = 0.3) -> bool:
    """Whether a planned polyline passes through the doorway segment (within tol_m of its middle
    part, sampled every 5 cm)."""
    if len(route) < 2:
        return False
    pts = [route[0]]
    for a, b in zip(route[:-1], route[1:]):
        n = max(1, int(math.ceil(np.linalg.norm(b - a) / 0.05)))
        pts.extend(a + (b - a) * (k / n) for k in range(1, n + 1))
    return bool((distance_to_segment(np.array(pts), seg) < tol_m).any())


def tasks_for(world, room_index: int, n: int, seed: int, radius_m: float) -> list[tuple[np.ndarray, bool]]:
    """n seeded (start pose, into the room?) pairs: half start outside the changed room (goal: the
    room), half inside it (goal: another room). Starts lie where the robot fits."""
    rng = np.random.Generator(np.random.PCG64([seed, 0x11FE]))
    x0, x1, y0, y1 = world.extent
    xs, ys = np.arange(x0, x1, 0.25), np.arange(y0, y1, 0.25)
    grid = np.array([(x, y) for x in xs for y in ys])
    clear = world.clearance_at(grid) >= radius_m + 0.35
    where = world.room_index(grid)
    inside, outside = grid[clear & (where == room_index)], grid[clear & (where >= 0) & (where != room_index)]
    out = []
    for k in range(n):
        into = k % 2 == 0
        pool = outside if into else inside
        xy = pool[int(rng.integers(len(pool)))]
        out.append((np.array([xy[0], xy[1], float(rng.uniform(-math.pi, math.pi))]), into))
    return out


def drive(name, mem, featurizer, world, changed_room, other_label, room_label, tasks, change, seed, noise, radius_m):
    lw = LearnedWorld(name, mem, world, featurizer, np.zeros((1, 3)), [None])
    rows = []
    for k, (start, into) in enumerate(tasks):
        goal = room_label if into else other_label(start)
        out = run_task(lw, Task(start, goal), odometry_noise=noise, seed=seed + k, radius_m=radius_m)
        end = out.truth[-1]
        where = world.room_index(end[None, :2])[0]
        right = (where == changed_room) if into else (where >= 0 and world.rooms[where].label == goal)
        arrived = bool(out.stopped and right)
        through_old = sum(crosses(r, change.closed) for r in out.routes)
        shortest = shortest_path_m(world, start[:2], end[:2], radius_m) if arrived else None
        rows.append({"memory": name, "task": k, "into_room": into, "goal": goal, "arrived": arrived,
                     "stopped": bool(out.stopped), "reason": out.reason, "steps": out.steps,
                     "driven_m": round(float(out.driven_m), 2),
                     "shortest_m": None if shortest is None else round(float(shortest), 2),
                     "routes": len(out.routes), "routes_through_closed_door": int(through_old),
                     "blocked_replans": sum("blocked" in r for r in out.replan_reasons),
                     "collisions": int(out.collisions)})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laps", type=int, default=4)
    ap.add_argument("--change-at", type=int, default=2)
    ap.add_argument("--tasks", type=int, default=6)
    ap.add_argument("--odometry-noise", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--radius", type=float, default=0.1)
    ap.add_argument("--json", action="store_true", help="one JSON row per task, then the summary")
    a = ap.parse_args()

    t0 = time.perf_counter()
    office = build_office(0)
    changed, change = office_change(office)
    room = next(i for i, r in enumerate(changed.rooms) if r.label == change.new_label)
    run = Lifelong("sim:office", laps=a.laps, change_at=a.change_at, odometry_noise=a.odometry_noise, seed=a.seed)
    memories = {}
    run.run(stop_after=a.change_at)
    memories["before"] = copy.deepcopy(run.memory_)
    run.run(stop_after=1)
    memories["met"] = copy.deepcopy(run.memory_)
    run.run()
    memories["last"] = copy.deepcopy(run.memory_)
    print(f"learned {a.laps} laps in {time.perf_counter() - t0:.0f} s; blocked links at the end: "
          f"{len(run.memory_.blocked_links())}", file=sys.stderr)
    featurizer = Featurizer("camera", seed=a.seed)
    tasks = tasks_for(changed, room, a.tasks, a.seed, a.radius)

    def other_label(start):  # leaving the room: the nearest other room's label that the map knows
        labels = [r for r in changed.rooms if r.label not in ("corridor", change.new_label)]
        d = [np.linalg.norm(r.outline.mean(0) - start[:2]) for r in labels]
        return labels[int(np.argmin(d))].label

    rows = []
    for name, mem in memories.items():
        room_label = change.new_label if name != "before" else change.old_label
        rows += drive(name, mem, featurizer, changed, room, other_label, room_label, tasks, change, a.seed,
                      a.odometry_noise, a.radius)
        print(f"{name}: done at {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    summary = []
    for name in memories:
        rs = [r for r in rows if r["memory"] == name]
        ok = [r for r in rs if r["arrived"]]
        summary.append({
            "memory": name, "tasks": len(rs), "arrived": len(ok),
            "into_room_arrived": sum(r["arrived"] for r in rs if r["into_room"]),
            "into_room_tasks": sum(r["into_room"] for r in rs),
            "routes_through_closed_door": sum(r["routes_through_closed_door"] for r in rs),
            "blocked_replans": sum(r["blocked_replans"] for r in rs),
            "collisions": sum(r["collisions"] for r in rs),
            "length_ratio": round(float(np.mean([r["driven_m"] / r["shortest_m"] for r in ok if r["shortest_m"]])), 2)
            if ok else None,
        })
    if a.json:
        for r in rows:
            print(json.dumps(r))
        print(json.dumps({"summary": summary, "change": change.to_dict(), "args": vars(a)}))
        return
    print("| memory | arrived | into the room | routes through the walled-up door | blocked replans | collisions | driven / shortest |")
    print("|---|---|---|---|---|---|---|")
    for s in summary:
        print(f"| {s['memory']} | {s['arrived']}/{s['tasks']} | {s['into_room_arrived']}/{s['into_room_tasks']} | "
              f"{s['routes_through_closed_door']} | {s['blocked_replans']} | {s['collisions']} | {s['length_ratio']} |")
    for r in rows:
        if not r["arrived"]:
            print(f"  {r['memory']} task {r['task']} ({'into' if r['into_room'] else 'out of'} the room, goal {r['goal']}): "
                  f"{r['reason']}", file=sys.stderr)


if __name__ == "__main__":
    main()
