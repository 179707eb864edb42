"""The figures of docs/vision.md: what the three cameras see along a procedural building's tour,
and the building with the map learned in it.

    python benchmarks/vision_figures.py --seed 1000 --out docs/figures \
        [--map /tmp/b1000-hard/map.db]   # the map of `topomem map sim:building:seed=1000 --camera hard`

Writes vision_cameras.png (rows: easy, hard, hard in a second run (people and furniture moved),
blind; columns: frames along the tour) and vision_building.png (the building's rooms and, given
--map, the EPMN places and their edges learned by that run).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from topomem.sim import Camera, build_building, building_tour  # noqa: E402
from topomem.sim.sensors import frame_rng  # noqa: E402


def cameras(seed: int, out: Path, n: int = 8) -> Path:
    world = build_building(seed)
    times, poses = building_tour(world, laps=1, seed=seed)
    idx = np.linspace(40, len(poses) - 40, n).astype(int)
    rows = [("easy", Camera(mode="easy"), 0), ("hard (run seed 0)", Camera(mode="hard"), 0),
            ("hard (run seed 1)", Camera(mode="hard"), 1), ("blind", Camera(mode="blind"), 0)]
    fig, axes = plt.subplots(len(rows), n, figsize=(1.6 * n, 1.35 * len(rows) + 0.3))
    for r, (name, cam, run) in enumerate(rows):
        for c, i in enumerate(idx):
            img = cam.render(world, poses[i], "cloudy", frame_rng(run, int(i), "camera"), time_s=float(times[i]),
                             run=run)
            ax = axes[r, c]
            ax.imshow(img)
            ax.set_xticks([])
            ax.set_yticks([])
            if c == 0:
                ax.set_ylabel(name, fontsize=7)
            if r == 0:
                ax.set_title(f"frame {i}: {world.label_at(poses[i, :2])}", fontsize=6)
    fig.suptitle(f"sim:building:seed={seed}: the same poses through the three cameras", fontsize=8)
    fig.tight_layout()
    path = out / "vision_cameras.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def building(seed: int, out: Path, map_db: Path | None) -> Path:
    world = build_building(seed)
    _, poses = building_tour(world, laps=1, seed=seed)
    fig, ax = plt.subplots(figsize=(9, 7))
    x0, x1, y0, y1 = world.extent
    ax.imshow(world.occupied, cmap="gray_r", extent=(x0, x1, y0, y1), alpha=0.6, interpolation="nearest")
    for r in world.rooms:
        o = np.vstack((r.outline, r.outline[:1]))
        ax.plot(o[:, 0], o[:, 1], lw=0.4, color="tab:blue")
        if r.label != "corridor":
            ax.text(*r.centre, r.label, fontsize=6, ha="center", va="center", color="tab:blue")
    ax.plot(poses[:, 0], poses[:, 1], lw=0.5, color="tab:orange", label="tour (one lap)")
    title = f"sim:building:seed={seed}: {sum(r.label != 'corridor' for r in world.rooms)} rooms"
    if map_db is not None:
        from topomem import Memory

        mem = Memory.load(map_db)
        g = mem.to_networkx()
        xy = {n: (d["x"], d["y"]) for n, d in g.nodes(data=True)}
        for a, b in g.edges():
            ax.plot([xy[a][0], xy[b][0]], [xy[a][1], xy[b][1]], lw=0.3, color="k", alpha=0.5)
        pts = np.array(list(xy.values()))
        ax.scatter(pts[:, 0], pts[:, 1], s=3, color="tab:red", zorder=3, label=f"EPMN places ({len(pts)})")
        title += f"; the map learned through the hard camera ({map_db.parent.name})"
    ax.set_title(title, fontsize=8)
    ax.set_aspect("equal")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    path = out / "vision_building.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--out", type=Path, default=Path("docs/figures"))
    ap.add_argument("--map", type=Path, default=None, help="a map.db learned in the building")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    print(cameras(a.seed, a.out))
    print(building(a.seed, a.out, a.map))


if __name__ == "__main__":
    main()
