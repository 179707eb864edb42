"""Figures a person can look at: the paper's Figure 2 for a run, camera strips, worlds."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from topomem.memory import Memory  # noqa: E402
from topomem.sim.world import World  # noqa: E402


def draw_world(ax, world: World | None, rooms: bool = False) -> None:
    if world is None:
        return
    x0, x1, y0, y1 = world.extent
    ax.imshow(~world.occupied, cmap="gray", extent=(x0, x1, y0, y1), origin="upper", alpha=0.45,
              interpolation="nearest")
    if rooms:
        for r in world.rooms:
            c = r.centre
            ax.text(c[0], c[1], r.label, fontsize=7, ha="center", color="tab:blue")


def _label_colours(labels):
    names = sorted({l for l in labels if l is not None})
    cmap = plt.get_cmap("tab20")
    return {n: cmap(i % 20) for i, n in enumerate(names)}


def _identity(xy: np.ndarray) -> np.ndarray:
    return np.asarray(xy, float)


def _node_xy(g, to_world) -> tuple[list, np.ndarray]:
    ids = list(g.nodes)
    xy = np.array([[g.nodes[n]["x"], g.nodes[n]["y"]] for n in ids]).reshape(-1, 2)
    return ids, to_world(xy)


def plot_path(ax, path: np.ndarray, world: World | None = None, what: str = "path") -> None:
    """The robot's path (N x 2, m, in the world's frame) over the occupancy map; `what` says
    which path it is (the truth, the input odometry)."""
    draw_world(ax, world, rooms=True)
    ax.plot(path[:, 0], path[:, 1], "-", color="tab:red", lw=0.8)
    ax.plot(*path[0], "go", ms=5)
    ax.set(title=f"{what} (green: start)", xlabel="x (m)", ylabel="y (m)", aspect="equal")


def draw_hits(ax, mem: Memory, to_world=_identity) -> bool:
    """The memory's laser hit grid (the walls as the robot saw them), where it has one."""
    field = getattr(mem, "field_", None)
    if field is None or not len(field):
        return False
    xy = to_world((field.cells() + 0.5) * field.res_m)
    ax.scatter(xy[:, 0], xy[:, 1], s=2.0, marker="s", c="0.45", linewidths=0, zorder=1)
    return True


def fit_layout(lo: np.ndarray, hi: np.ndarray, panels: int, legend: bool = False):
    """(rows, columns, figsize) in which `panels` maps of the extent lo..hi fill the figure: side
    by side for a tall or square extent, stacked for a wide one; room on the right for a legend."""
    w, h = max(hi[0] - lo[0], 1.0), max(hi[1] - lo[1], 1.0)
    aspect = h / w
    if aspect < 0.75:  # wide: one above the other
        width = 12.0
        return panels, 1, (width + (2.6 if legend else 0.0), panels * (width * aspect + 0.9) + 0.6)
    height = 6.0
    return 1, panels, (panels * (height / aspect + 0.6) + (2.6 if legend else 0.0), height + 1.0)


def plot_episodic(ax, mem: Memory, world: World | None = None, to_world=_identity) -> None:
    """EPMN places and edges over the occupancy map."""
    from matplotlib.collections import LineCollection

    draw_world(ax, world)
    g = mem.to_networkx()
    ids, pts = _node_xy(g, to_world)
    row = {n: i for i, n in enumerate(ids)}
    segs = [(pts[row[a]], pts[row[b]]) for a, b, d in g.edges(data=True) if d["age"] is not None and a < b]
    ax.scatter(pts[:, 0], pts[:, 1], s=3, c="tab:orange", linewidths=0, zorder=3)
    ax.add_collection(LineCollection(segs, colors="tab:cyan", linewidths=0.6, alpha=0.9, zorder=4))
    ax.set(title=f"EPMN: {g.number_of_nodes()} places, {mem.episodic.n_edges} edges", xlabel="x (m)",
           ylabel="y (m)", aspect="equal")


def plot_semantic(ax, mem: Memory, world: World | None = None, to_world=_identity) -> None:
    """SMN regions coloured by label, with the places they hold."""
    from matplotlib.collections import LineCollection

    draw_world(ax, world)
    g = mem.to_networkx()
    sg = mem.to_networkx("semantic")
    colours = _label_colours([d["label"] for _, d in sg.nodes(data=True)])
    ids, pts = _node_xy(g, to_world)
    place_labels = [sg.nodes[g.nodes[n]["region"]]["label"] for n in ids]
    sids, spts = _node_xy(sg, to_world)
    srow = {n: i for i, n in enumerate(sids)}
    ax.add_collection(LineCollection([(spts[srow[a]], spts[srow[b]]) for a, b in sg.edges()], colors="k",
                                     linewidths=0.6))
    slabels = [sg.nodes[n]["label"] for n in sids]
    for lab, c in colours.items():
        here = np.array([l == lab for l in place_labels], bool)
        ax.scatter(pts[here, 0], pts[here, 1], s=2, color=c)
        mine = np.array([l == lab for l in slabels], bool)
        ax.scatter(spts[mine, 0], spts[mine, 1], s=40, color=c, edgecolors="k", label=lab, zorder=3)
    if colours:  # beside the map, where it covers nothing
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), markerscale=0.6, borderaxespad=0.0,
                  ncol=1 + len(colours) // 24, title="region label", title_fontsize=7)
    ax.set(title=f"SMN: {sg.number_of_nodes()} regions", xlabel="x (m)", ylabel="y (m)", aspect="equal")


def figure_run(mem: Memory, path: np.ndarray, world: World | None, nodes_over_time, tqe_over_time,
               out_dir: str | Path, title: str = "", to_world=None, path_is: str = "path") -> list[Path]:
    """Write map.png (path, EPMN, SMN) and growth.png (node counts and TQE over time) to out_dir.
    `to_world` maps the frames' positions into the world's frame (COLD: places.lst -> map);
    `path_is` names the path (its panel's title: the ground truth, or the input odometry)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    to_world = to_world or _identity
    path = to_world(path)
    lo, hi = path.min(axis=0) - 1.0, path.max(axis=0) + 1.0
    if world is not None:  # the whole building, so that no room's name is cut at the edge
        x0, x1, y0, y1 = world.extent
        lo, hi = np.minimum(lo, [x0, y0]), np.maximum(hi, [x1, y1])
    rows, cols, size = fit_layout(lo, hi, 3, legend=True)
    fig, axes = plt.subplots(rows, cols, figsize=size, layout="constrained")
    axes = np.ravel(axes)
    if world is None:
        for ax in axes:
            draw_hits(ax, mem, to_world)
    plot_path(axes[0], path, world, path_is)
    plot_episodic(axes[1], mem, world, to_world)
    plot_semantic(axes[2], mem, world, to_world)
    for ax in axes:
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    fig.suptitle(title)
    files = [out / "map.png"]
    fig.savefig(files[0], dpi=110)
    plt.close(fig)
    if nodes_over_time is not None and len(nodes_over_time.values):
        # (metrics.Thinned: block means of at most a few thousand blocks)
        frame, counts = nodes_over_time.series()
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4))
        a1.plot(frame, counts[:, 0], label="EPMN places")
        a1.plot(frame, counts[:, 1], label="SMN regions")
        a1.set(xlabel="frame", ylabel="nodes", title="map size")
        a1.legend()
        at, tqe = tqe_over_time.series()
        tqe = tqe[:, 0]
        k = max(1, len(tqe) // 100)
        a2.plot(at, np.convolve(tqe, np.ones(k) / k, mode="same"))
        a2.set(xlabel="frame", ylabel="TQE (input space)", title="EPMN quantization error (running mean)")
        fig.tight_layout()
        files.append(out / "growth.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    return files


def figure_localization(mem: Memory, rows: list[dict], world: World | None, out_file: str | Path,
                        title: str = "", to_world=None) -> Path:
    """The localizer's estimate, the raw odometry and the truth over the map, and the error over time."""
    to_world = to_world or _identity
    if not isinstance(rows, dict):  # per-frame rows, or already columns (metrics.read_columns)
        rows = {k: np.array([r[k] for r in rows]) for k in ("true_x", "true_y", "est_x", "est_y", "odom_x",
                                                             "odom_y", "localized")}
    true = to_world(np.column_stack((rows["true_x"], rows["true_y"])))
    est = to_world(np.column_stack((rows["est_x"], rows["est_y"])))
    odo = to_world(np.column_stack((rows["odom_x"], rows["odom_y"])))
    fig, (ax, a2) = plt.subplots(1, 2, figsize=(15, 6.5), gridspec_kw={"width_ratios": [1.6, 1]})
    draw_world(ax, world)
    _, places = _node_xy(mem.to_networkx(), to_world)
    if len(places):
        ax.scatter(places[:, 0], places[:, 1], s=5, c="0.6", label="places")
    ax.plot(odo[:, 0], odo[:, 1], "-", c="tab:red", lw=1, alpha=0.8, label="raw odometry")
    ax.plot(true[:, 0], true[:, 1], "-", c="k", lw=1.5, label="truth")
    lost = ~np.asarray(rows["localized"], dtype=bool)
    ax.scatter(est[~lost, 0], est[~lost, 1], s=4, c="tab:blue", label="estimate (localized)")
    ax.scatter(est[lost, 0], est[lost, 1], s=4, c="tab:orange", label="estimate (lost)")
    lo = np.minimum(true.min(0), est.min(0)) - 1.0
    hi = np.maximum(true.max(0), est.max(0)) + 1.0
    ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), aspect="equal", title=title)
    ax.legend(loc="best", fontsize=8)
    err = np.linalg.norm(est - true, axis=1)
    a2.semilogy(np.maximum(err, 1e-3), lw=1, label="estimate")
    a2.semilogy(np.maximum(np.linalg.norm(odo - true, axis=1), 1e-3), lw=1, c="tab:red", label="raw odometry")
    a2.axhline(0.25, c="0.5", ls="--", lw=1)
    a2.set(xlabel="frame", ylabel="error against truth (m)", title="position error")
    a2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_file, dpi=110)
    plt.close(fig)
    return Path(out_file)


def figure_loop_closure(maps: list[tuple[str, Memory, dict]], world: World | None, out_file: str | Path,
                        title: str = "") -> Path:
    """Maps learned from the same drifting run side by side (e.g. without and with loop closure):
    each place drawn at its stored position, coloured by its distance from its ground-truth
    position (`truth`: place id -> true (x, y), the mean true position of the frames it won)."""
    fig, axes = plt.subplots(1, len(maps), figsize=(7.5 * len(maps), 6.5), squeeze=False)
    for ax, (name, mem, truth) in zip(axes[0], maps):
        draw_world(ax, world)
        g = mem.to_networkx()
        ids, pts = _node_xy(g, _identity)
        err = np.array([np.hypot(*(pts[k] - truth[i])) if i in truth else np.nan for k, i in enumerate(ids)])
        sc = ax.scatter(pts[:, 0], pts[:, 1], s=5, c=np.nan_to_num(err, nan=0.0), cmap="viridis", vmin=0.0,
                        vmax=max(1.0, float(np.nanpercentile(err, 95))) if np.isfinite(err).any() else 1.0)
        ax.set(title=f"{name}: {len(ids)} places, median error {np.nanmedian(err):.2f} m", xlabel="x (m)",
               ylabel="y (m)", aspect="equal")
        fig.colorbar(sc, ax=ax, label="place error against truth (m)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out_file, dpi=110)
    plt.close(fig)
    return Path(out_file)


def figure_camera_strip(images: list[np.ndarray], out_file: str | Path, titles=None) -> Path:
    """A strip of camera frames along a route."""
    fig, axes = plt.subplots(1, len(images), figsize=(2.2 * len(images), 2.0))
    for i, (ax, im) in enumerate(zip(np.atleast_1d(axes), images)):
        ax.imshow(im)
        ax.set_axis_off()
        if titles:
            ax.set_title(titles[i], fontsize=7)
    fig.tight_layout()
    fig.savefig(out_file, dpi=110)
    plt.close(fig)
    return Path(out_file)


def plot_route(ax, mem: Memory, plan, world: World | None = None, to_world=_identity) -> None:
    """A plan (`topomem.nav.Plan`) over the EPMN: driven steps solid, never-driven steps dashed,
    the start and the goal place marked, and the places of a label goal ringed."""
    from matplotlib.collections import LineCollection

    plot_episodic(ax, mem, world, to_world)
    if plan.goal.get("kind") == "label":
        mine = mem.places_of(plan.goal["label"])
        if mine.size:
            pts = to_world(mem.place_positions(mine))
            ax.scatter(pts[:, 0], pts[:, 1], s=30, facecolors="none", edgecolors="tab:purple", lw=0.8,
                       label=f"places of {plan.goal['label']!r}", zorder=3)
    if plan.path:
        xy = to_world(mem.place_positions(plan.path))
        segs = list(zip(xy[:-1], xy[1:]))
        driven = np.array([a["driven"] for a in plan.actions], bool)
        if driven.any():
            ax.add_collection(LineCollection([s for s, d in zip(segs, driven) if d], colors="tab:blue",
                                             linewidths=2.0, label="route (driven links)", zorder=4))
        if (~driven).any():
            ax.add_collection(LineCollection([s for s, d in zip(segs, driven) if not d], colors="tab:red",
                                             linewidths=2.0, linestyles="--", label="route (never driven)",
                                             zorder=4))
        ax.plot(*xy[0], "o", color="tab:green", ms=8, label=f"start (place {plan.path[0]})", zorder=5)
        ax.plot(*xy[-1], "*", color="tab:red", ms=13, label=f"goal (place {plan.path[-1]})", zorder=5)
    if plan.goal.get("kind") == "position":
        ax.plot(*to_world(np.array([plan.goal["position"]]))[0], "x", color="k", ms=8, label="asked position",
                zorder=5)
    what = {"label": lambda g: f"label {g['label']!r}", "position": lambda g: f"position {tuple(g['position'])}",
            "place": lambda g: f"place {g['place']}"}[plan.goal["kind"]](plan.goal)
    if plan.ok:
        ax.set_title(f"route to {what}: {len(plan.path)} places, {plan.length_m:.2f} m")
    else:
        ax.set_title(f"no route to {what}", fontsize=9)
    ax.scatter([], [], s=6, c="tab:orange", label="places")
    ax.plot([], [], "-", c="tab:cyan", lw=0.6, alpha=0.9, label="edges")


def figure_route(mem: Memory, plan, out_file: str | Path, world: World | None = None, title: str = "",
                 to_world=None) -> Path:
    """Write the plan over the map (`plot_route`) to out_file (a PNG)."""
    to_world = to_world or _identity
    pts = to_world(mem.place_positions())
    lo, hi = (pts.min(axis=0) - 1.0, pts.max(axis=0) + 1.0) if len(pts) else (np.zeros(2), np.ones(2))
    _, _, size = fit_layout(lo, hi, 1, legend=True)
    fig, ax = plt.subplots(figsize=size, layout="constrained")
    walls = world is not None or draw_hits(ax, mem, to_world)
    plot_route(ax, mem, plan, world, to_world)
    if walls:
        ax.scatter([], [], s=8, marker="s", c="0.35", label="walls (laser hits)" if world is None else "walls")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    if len(pts):
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    if title:
        fig.suptitle(title)
    fig.savefig(out_file, dpi=110)
    plt.close(fig)
    return Path(out_file)
