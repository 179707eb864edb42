"""The figure of closed-loop navigation: planned and driven routes over the map, the places
coloured by the behaviour of their region."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from topomem.nav.behaviours import BehaviourTable

BEHAVIOUR_COLOURS = {"wall-following": "tab:blue", "obstacle-avoidance": "tab:orange", "doorway": "tab:green"}


def figure_navigation(learned, outcomes, out_file: str | Path, behaviours: BehaviourTable | None = None,
                      title: str = "", max_tasks: int = 12) -> Path:
    """Write a PNG: the occupancy grid, every place coloured by its region's behaviour, and for
    the first `max_tasks` tasks the routes planned (dashed, each replan) and driven (solid, true
    pose), start (circle) and stop (square; green arrived in the goal, red not)."""
    from topomem.eval.plots import draw_world, fit_layout, plt

    table = behaviours or BehaviourTable()
    mem = learned.memory
    x0, x1, y0, y1 = learned.world.extent
    _, _, size = fit_layout(np.array([x0, y0]), np.array([x1, y1]), 1, legend=True)
    fig, ax = plt.subplots(figsize=size, layout="constrained")
    draw_world(ax, learned.world)
    ids = mem.place_ids()
    xy = mem.place_positions()
    names = [table(mem.region_label(int(i))).name for i in ids]
    others = iter(["tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan"])
    colours = dict(BEHAVIOUR_COLOURS)
    for n in sorted(set(names)):
        colours.setdefault(n, next(others, "grey"))
        m = np.array([k == n for k in names])
        ax.scatter(xy[m, 0], xy[m, 1], s=6, color=colours[n], alpha=0.5, label=f"places: {n}", zorder=2)
    cmap = plt.get_cmap("tab10")
    for k, o in enumerate(outcomes[:max_tasks]):
        c = cmap(k % 10)
        for r in o.routes:
            ax.plot(r[:, 0], r[:, 1], "--", color=c, lw=0.9, alpha=0.7, zorder=3)
        t = o.truth
        ax.plot(t[:, 0], t[:, 1], "-", color=c, lw=1.6, zorder=4,
                label=f"task {k}: to {o.task.goal}" + ("" if o.success else " (failed)"))
        ax.plot(*t[0, :2], "o", color=c, ms=6, zorder=5)
        ax.plot(*t[-1, :2], "s", color="green" if o.success else "red", ms=6, zorder=5)
    ax.set_aspect("equal")
    ax.plot([], [], "--", color="0.3", lw=0.9, label="planned (each plan)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(title + " (dashed: planned, solid: driven)")
    fig.savefig(out_file, dpi=110)
    plt.close(fig)
    return Path(out_file)
