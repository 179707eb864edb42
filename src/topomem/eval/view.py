"""A recording of a run for the rerun viewer (`pip install -e ".[view]"`): `topomem map ... --rrd
run.rrd`, then `rerun run.rrd`.

What it holds (entity paths):

- `map/laser_hits`: the laser hit grid's cells (static);
- `map/places`, `map/edges`: the EPMN places (coloured by their region's label) and their edges;
- `map/regions`: the SMN regions, coloured and named by label;
- on the `frame` timeline: `run/estimate` and `run/truth` (one point each), `run/particles`
  (the localizer's particles, at most 200, when it runs), and `camera` (the learning pass's
  snapshots);
- `run/estimate_path`, `run/truth_path`: the whole trajectories (static).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

MAX_PARTICLES = 200


def _rerun():
    try:
        import rerun as rr
    except ImportError:
        raise ImportError("a recording needs rerun-sdk: pip install 'topomem[view]'") from None
    return rr


def _colour(label: str | None) -> list[int]:
    """A steady colour per label (grey for none)."""
    if label is None:
        return [150, 150, 150]
    h = 0
    for ch in label.encode():
        h = (h * 131 + ch) & 0xFFFFFF
    rng = np.random.default_rng(h)
    return [int(v) for v in rng.integers(40, 230, 3)]


class Recorder:
    """Writes an .rrd file as a run goes: `frame(row, mem)` for every scored frame (the rows of
    frames.csv), `snapshot(index, image)`, then `finish(mem)` for the map."""

    def __init__(self, path: str | Path, name: str = "topomem"):
        rr = _rerun()
        self.rr = rr
        self.path = Path(path)
        self.rec = rr.RecordingStream("topomem", recording_id=str(name))
        self.rec.save(str(self.path))
        self.est: list[tuple[float, float]] = []
        self.truth: list[tuple[float, float]] = []

    def frame(self, row: dict, mem=None) -> None:
        rr, rec = self.rr, self.rec
        rec.set_time("frame", sequence=int(row["index"]))
        e = (float(row["est_x"]), float(row["est_y"]))
        t = (float(row["true_x"]), float(row["true_y"]))
        self.est.append(e)
        self.truth.append(t)
        rec.log("run/estimate", rr.Points2D([e], colors=[[230, 60, 40]], radii=0.12))
        rec.log("run/truth", rr.Points2D([t], colors=[[40, 160, 60]], radii=0.08))
        loc = mem.tracker.localizer_ if mem is not None else None
        if loc is not None and getattr(mem, "last_odometry_", None) is not None:
            p = loc.particles_
            if len(p):
                step = -(-len(p) // MAX_PARTICLES)  # ceil: at most MAX_PARTICLES
                rec.log("run/particles", rr.Points2D(p[::step, :2], colors=[[240, 170, 40]], radii=0.03))

    def snapshot(self, index: int, image: np.ndarray) -> None:
        self.rec.set_time("frame", sequence=int(index))
        self.rec.log("camera", self.rr.Image(np.asarray(image, np.uint8)))

    def finish(self, mem) -> Path:
        rr, rec = self.rr, self.rec
        if self.est:
            rec.log("run/estimate_path", rr.LineStrips2D([self.est], colors=[[230, 60, 40]]), static=True)
            rec.log("run/truth_path", rr.LineStrips2D([self.truth], colors=[[40, 160, 60]]), static=True)
        field = getattr(mem, "field_", None)
        if field is not None and len(field):
            rec.log("map/laser_hits", rr.Points2D((field.cells() + 0.5) * field.res_m, colors=[[60, 60, 60]],
                                                  radii=field.res_m / 2), static=True)
        if mem.episodic is not None:
            g = mem.to_networkx("episodic")
            ids = list(g.nodes)
            xy = np.array([[g.nodes[n]["x"], g.nodes[n]["y"]] for n in ids], float).reshape(-1, 2)
            sg = mem.to_networkx("semantic")
            region_label = {n: d.get("label") for n, d in sg.nodes(data=True)}
            colours = [_colour(region_label.get(g.nodes[n].get("region"))) for n in ids]
            rec.log("map/places", rr.Points2D(xy, colors=colours, radii=0.06), static=True)
            at = {n: i for i, n in enumerate(ids)}
            strips = [[xy[at[u]].tolist(), xy[at[v]].tolist()] for u, v in g.edges if u < v or not g.has_edge(v, u)]
            if strips:
                rec.log("map/edges", rr.LineStrips2D(strips, colors=[[120, 120, 200]], radii=0.01), static=True)
            rid = list(sg.nodes)
            if rid:
                rxy = np.array([[sg.nodes[n]["x"], sg.nodes[n]["y"]] for n in rid], float)
                labels = [sg.nodes[n].get("label") or "unlabelled" for n in rid]
                rec.log("map/regions", rr.Points2D(rxy, colors=[_colour(sg.nodes[n].get("label")) for n in rid],
                                                   radii=0.2, labels=labels), static=True)
        rec.flush()
        rec.disconnect()
        return self.path


def read_recording(path: str | Path) -> dict[str, list]:
    """What an .rrd holds, by entity path: the rows of each component (for tests and checks)."""
    from rerun.chunk import RrdReader

    out: dict[str, list] = {}
    for chunk in RrdReader(str(path)).store().stream().to_chunks():
        rb = chunk.to_record_batch()
        for name in rb.schema.names:
            if ":" in name and not name.startswith("rerun."):
                out.setdefault(f"{chunk.entity_path}:{name}", []).extend(rb.column(name).to_pylist())
    return out
