"""A map or a run in the field's formats: TUM and KITTI trajectories (for evo), GraphML (both
layers), and the laser's hit grid as a ROS map_server map (YAML + PGM).

    from topomem.io.export import export
    export("run/map.db", "tum", "run/tum")          # run/tum/trajectory.tum, truth.tum
    export("run/map.db", "graphml", "map.graphml")
    export("run/map.db", "map_server", "laser_map")  # laser_map/map.yaml, map.pgm

The trajectories come from the run's frames.csv (beside the map.db, or in a folder given as the
source): the estimate (est_x, est_y, est_heading) and, where the run had ground truth, the truth
(true_x, true_y, true_heading), each at the frame's time.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

FORMATS = ("tum", "kitti", "graphml", "map_server")


def _run_folder(source: Path) -> Path:
    return source if source.is_dir() else source.parent


def read_trajectories(source: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(times, estimate N x 3, truth N x 3 or None) of the run in `source` (a run folder, or a
    map.db beside its frames.csv); the truth is None where the run had no ground truth."""
    folder = _run_folder(Path(source))
    frames = folder / "frames.csv"
    if not frames.is_file():
        raise FileNotFoundError(f"{frames} not found: tum and kitti export the trajectory of a `topomem map` or "
                                f"`topomem eval` run folder")
    times, est, truth = read_frames_csv(frames)
    metrics = folder / "metrics.json"
    if metrics.is_file():
        try:
            m = json.loads(metrics.read_text())
        except ValueError:
            m = {}
        if isinstance(m, dict) and "ground_truth" in m and m["ground_truth"] is None:
            truth = None
    return times, est, truth


def read_frames_csv(frames: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times, estimate, the true_* columns) of a frames.csv."""
    cols = ("time", "est_x", "est_y", "est_heading", "true_x", "true_y", "true_heading")
    with open(frames, newline="") as fh:
        r = csv.reader(fh)
        head = next(r, None)
        if head is None or any(c not in head for c in cols):
            raise ValueError(f"{frames} lacks the columns {', '.join(c for c in cols if c not in (head or []))}")
        at = [head.index(c) for c in cols]
        try:
            rows = np.array([[float(rec[i]) for i in at] for rec in r], dtype=float).reshape(-1, len(cols))
        except (ValueError, IndexError):
            raise ValueError(f"{frames}: a row that is not numbers in {', '.join(cols)}") from None
    return rows[:, 0], rows[:, 1:4], rows[:, 4:7]


def write_tum(path: str | Path, times: np.ndarray, poses: np.ndarray) -> Path:
    """`t x y z qx qy qz qw` a line (z = 0, the heading as a rotation about z)."""
    path = Path(path)
    with open(path, "w") as fh:
        for t, (x, y, a) in zip(np.asarray(times, float).tolist(), np.asarray(poses, float).tolist()):
            fh.write(f"{t!r} {x!r} {y!r} 0 0 0 {math.sin(a / 2)!r} {math.cos(a / 2)!r}\n")
    return path


def write_kitti(path: str | Path, poses: np.ndarray) -> Path:
    """A 3 x 4 pose matrix a line, row-major (KITTI odometry): the plane is x-y, as in TUM."""
    path = Path(path)
    with open(path, "w") as fh:
        for x, y, a in np.asarray(poses, float).tolist():
            c, s = math.cos(a), math.sin(a)
            fh.write(" ".join(repr(float(v)) for v in (c, -s, 0.0, x, s, c, 0.0, y, 0.0, 0.0, 1.0, 0.0)) + "\n")
    return path


def ape_rmse(estimate: np.ndarray, truth: np.ndarray) -> float:
    """RMS of the position error after the best rigid alignment of the estimate to the truth
    (what `evo_ape tum truth.tum trajectory.tum -a` reports as rmse)."""
    from topomem.slam.geometry import align_rigid

    est, ref = np.asarray(estimate, float)[:, :2], np.asarray(truth, float)[:, :2]
    r, t = align_rigid(est, ref)
    return float(np.sqrt(np.mean(np.sum((est @ r.T + t - ref) ** 2, axis=1))))


def export_trajectory(source: str | Path, out: str | Path, fmt: str = "tum") -> list[Path]:
    """The run's estimate (and truth, where known) into the folder `out`: trajectory.tum and
    truth.tum, or for kitti trajectory.txt, truth.txt and times.txt."""
    times, est, truth = read_trajectories(source)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    if fmt == "tum":
        files.append(write_tum(out / "trajectory.tum", times, est))
        if truth is not None:
            files.append(write_tum(out / "truth.tum", times, truth))
    else:
        files.append(write_kitti(out / "trajectory.txt", est))
        if truth is not None:
            files.append(write_kitti(out / "truth.txt", truth))
        (out / "times.txt").write_text("".join(f"{t!r}\n" for t in np.asarray(times, float).tolist()))
        files.append(out / "times.txt")
    return files


def _graphml_value(v):
    """A value GraphML holds (bool, int, float, str), or None to leave the attribute out."""
    if v is None:
        return None
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, str):
        return v
    return None


def memory_graph(mem):
    """Both layers as one networkx DiGraph that GraphML can hold: places `p<id>` (layer episodic)
    and regions `r<id>` (layer semantic) with their attributes, the places' edges and links,
    the regions' edges both ways, and a `member` edge from each place to its region. Attributes
    that are None (an edge's age where it has none) are left out."""
    import networkx as nx

    g = nx.DiGraph()
    ep, sm = mem.to_networkx("episodic"), mem.to_networkx("semantic")

    def attrs(d):
        return {k: v for k, v in ((k, _graphml_value(v)) for k, v in d.items()) if v is not None}

    for n, d in ep.nodes(data=True):
        g.add_node(f"p{n}", layer="episodic", id=int(n), **attrs({k: v for k, v in d.items() if k != "region"}))
    for n, d in sm.nodes(data=True):
        g.add_node(f"r{n}", layer="semantic", id=int(n), **attrs(d))
    for u, v, d in ep.edges(data=True):
        g.add_edge(f"p{u}", f"p{v}", kind="episodic", **attrs(d))
    for u, v, d in sm.edges(data=True):
        g.add_edge(f"r{u}", f"r{v}", kind="semantic", **attrs(d))
        g.add_edge(f"r{v}", f"r{u}", kind="semantic", **attrs(d))
    for n, d in ep.nodes(data=True):
        region = d.get("region")
        if region is not None and f"r{region}" in g:
            g.add_edge(f"p{n}", f"r{region}", kind="member")
    return g


def write_graphml(mem, path: str | Path) -> Path:
    import networkx as nx

    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a folder: give a file name such as {path / 'map.graphml'}")
    path.parent.mkdir(parents=True, exist_ok=True)
    nx.write_graphml(memory_graph(mem), path)
    return path


def write_map_server(mem, out: str | Path, margin_m: float = 1.0) -> list[Path]:
    """The laser's hit grid as map.yaml + map.pgm in the folder `out`: hit cells occupied (0),
    cells within the hits' box that no beam hit free (254). The grid lies in the map's frame
    (origin: the lower-left cell's corner, yaw 0)."""
    field = mem.field_
    if field is None or len(field) == 0:
        raise ValueError("the map holds no laser hits (learned without a laser, or laser_field off): "
                         "map_server needs them")
    res = field.res_m
    cells = field.cells()
    pad = int(math.ceil(margin_m / res))
    lo = cells.min(axis=0) - pad
    hi = cells.max(axis=0) + pad
    w, h = (hi - lo + 1).tolist()
    grid = np.full((h, w), 254, np.uint8)
    grid[h - 1 - (cells[:, 1] - lo[1]), cells[:, 0] - lo[0]] = 0  # row 0 is the top (largest y)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pgm = out / "map.pgm"
    with open(pgm, "wb") as fh:
        fh.write(f"P5\n{w} {h}\n255\n".encode())
        fh.write(grid.tobytes())
    # cell (i, j) spans [i * res, (i + 1) * res): the grid's corner is at lo * res
    yaml_text = (f"image: map.pgm\nresolution: {res!r}\norigin: [{float(lo[0] * res)!r}, {float(lo[1] * res)!r}, 0.0]\n"
                 f"negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n")
    (out / "map.yaml").write_text(yaml_text)
    return [out / "map.yaml", pgm]


def export(source: str | Path, fmt: str, out: str | Path) -> list[Path]:
    """`source` (a map.db, or a run folder holding one) in `fmt` (FORMATS) at `out`; returns the
    files written. FileNotFoundError / ValueError name what is missing or wrong."""
    from topomem.memory import Memory

    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}: use {', '.join(FORMATS)}")
    source = Path(source)
    if not source.exists():
        raise FileNotFoundError(f"not found: {source}")
    if fmt in ("tum", "kitti"):
        return export_trajectory(source, out, fmt)
    db = source / "map.db" if source.is_dir() else source
    if not db.is_file():
        raise FileNotFoundError(f"{db} not found: {fmt} exports a map.db")
    mem = Memory.load(db)
    if fmt == "graphml":
        return [write_graphml(mem, out)]
    return write_map_server(mem, out)
