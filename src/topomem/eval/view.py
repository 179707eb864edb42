"""A run for the rerun viewer (`pip install -e ".[view]"`): `--rrd run.rrd` records it to a file
(`rerun run.rrd` later), `--view` streams it live to a viewer (spawned, or the one already
listening on rerun's port; `$TOPOMEM_VIEWER`, a viewer's gRPC address such as
`rerun+http://127.0.0.1:9876/relay`, connects to that one instead). Both together do both.

What it holds (entity paths), on the `frame` timeline unless static:

- `map/laser_hits`: the laser hit grid's cells; `map/walls`: the world's walls where the
  simulator knows them (static);
- `map/places`, `map/edges`: the EPMN places (coloured by their region's label) and their edges;
- `map/regions`: the SMN regions, coloured and named by label; the three as the map grows
  (every MAP_EVERY frames of a learning run) and as it ended (after the last frame; static for
  a map that does not change during the run: eval, navigate-bench);
- `run/estimate` and `run/truth` (one point each), `run/particles` (the localizer's particles, at
  most MAX_PARTICLES, when it runs), `camera` (the current camera frame, every CAMERA_EVERY
  frames), `run/route` (the planned route: navigate-bench's, per task on the `task` timeline);
- `run/estimate_path`, `run/truth_path`: the whole trajectories (static).
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import numpy as np

MAX_PARTICLES = 200
MAP_EVERY = 50  # frames between two pictures of a growing map
CAMERA_EVERY = 5  # frames between two camera images
VIEWER_ENV = "TOPOMEM_VIEWER"
VIEWER_PORT = 9876  # rerun's own default
VIEWER_SETTLE_S = 1.5  # seconds a spawned viewer gets to show it stays up
log = logging.getLogger("topomem")


def _rerun():
    try:
        import rerun as rr
    except ImportError:
        raise ImportError("--view and --rrd need rerun-sdk: pip install 'topomem[view]'") from None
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


class ViewerError(RuntimeError):
    """No viewer to stream to: none could be spawned, or none listens at $TOPOMEM_VIEWER."""


def viewer_sink(rr, rec):
    """Where a live view goes: the viewer at $TOPOMEM_VIEWER, else one spawned (or already
    listening) on rerun's port. RuntimeError when there is none to reach."""
    url = os.environ.get(VIEWER_ENV)
    if url:
        _check_reachable(url)
        return rr.GrpcSink(url)
    try:  # spawn blocks until the viewer listens, and uses one already running on the port
        rr.spawn(port=VIEWER_PORT, connect=False, recording=rec)
    except RuntimeError as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ViewerError(f"no rerun viewer could be started ({first}); install the viewer (pip install "
                          f"'topomem[view]' brings it), or set ${VIEWER_ENV} to a running viewer's address, or "
                          f"record with --rrd FILE instead") from None
    time.sleep(VIEWER_SETTLE_S)  # a viewer without a display quits at once: ask again
    try:
        _check_reachable(f"rerun+http://127.0.0.1:{VIEWER_PORT}/relay")
    except ViewerError:
        raise ViewerError("the rerun viewer started but quit at once (no display?); set $TOPOMEM_VIEWER to a "
                          "running viewer's address, or record with --rrd FILE instead") from None
    return rr.GrpcSink(f"rerun+http://127.0.0.1:{VIEWER_PORT}/relay")


def _check_reachable(url: str) -> None:
    import socket
    from urllib.parse import urlsplit

    u = urlsplit(url.replace("rerun+", "", 1))
    if not u.hostname or u.port is None:
        raise ViewerError(f"${VIEWER_ENV}={url!r} is not a viewer address such as "
                           f"rerun+http://127.0.0.1:{VIEWER_PORT}/relay")
    try:
        socket.create_connection((u.hostname, u.port), timeout=3).close()
    except OSError as e:
        raise ViewerError(f"no viewer listens at {url} (${VIEWER_ENV}): {e.strerror or e}") from None


class Recorder:
    """Sends a run to an .rrd file (`path`) and/or a live viewer (`view`) as it goes:
    `frame(row, mem)` for every scored frame (the rows of frames.csv), `camera(index, image)`,
    `learning(index, mem)` while a map is learned, `route(...)`, then `finish(mem)` for the map.
    ImportError without rerun-sdk; RuntimeError when no viewer can be reached or started."""

    def __init__(self, path: str | Path | None = None, name: str = "topomem", view: bool = False):
        rr = _rerun()
        self.rr = rr
        self.path = None if path is None else Path(path)
        self.rec = rr.RecordingStream("topomem", recording_id=str(name))
        sinks = [viewer_sink(rr, self.rec)] if view else []  # (first: no file is begun for a view that fails)
        if self.path is not None:
            sinks.append(rr.FileSink(str(self.path)))
        self.rec.set_sinks(*sinks)
        self.sinks = sinks
        self.est: list[tuple[float, float]] = []
        self.truth: list[tuple[float, float]] = []
        self.last_map: int | None = None  # the frame of the last picture of a growing map

    def frame(self, row: dict, mem=None) -> None:
        rr, rec = self.rr, self.rec
        rec.set_time("frame", sequence=int(row["index"]))
        e = (float(row["est_x"]), float(row["est_y"]))
        t = (float(row["true_x"]), float(row["true_y"]))
        self.est.append(e)
        self.truth.append(t)
        rec.log("run/estimate", rr.Points2D([e], colors=[[230, 60, 40]], radii=0.12))
        rec.log("run/truth", rr.Points2D([t], colors=[[40, 160, 60]], radii=0.08))
        self.particles(mem)

    def pose(self, index: int, xy, mem=None) -> None:
        """The memory's estimate at frame `index` (a run without frames.csv rows: lifelong)."""
        self.rec.set_time("frame", sequence=int(index))
        e = (float(xy[0]), float(xy[1]))
        self.est.append(e)
        self.rec.log("run/estimate", self.rr.Points2D([e], colors=[[230, 60, 40]], radii=0.12))
        self.particles(mem)

    def particles(self, mem) -> None:
        loc = mem.tracker.localizer_ if mem is not None else None
        if loc is not None and getattr(mem, "last_odometry_", None) is not None:
            p = loc.particles_
            if len(p):
                step = -(-len(p) // MAX_PARTICLES)  # ceil: at most MAX_PARTICLES
                self.rec.log("run/particles", self.rr.Points2D(p[::step, :2], colors=[[240, 170, 40]], radii=0.03))

    def camera(self, index: int, image: np.ndarray) -> None:
        """The camera frame at `index` (every CAMERA_EVERY-th is kept)."""
        if image is None or int(index) % CAMERA_EVERY:
            return
        self.rec.set_time("frame", sequence=int(index))
        self.rec.log("camera", self.rr.Image(np.asarray(image, np.uint8)))

    def snapshot(self, index: int, image: np.ndarray) -> None:
        self.rec.set_time("frame", sequence=int(index))
        self.rec.log("camera", self.rr.Image(np.asarray(image, np.uint8)))

    def frames(self, source):
        """`source` (topomem.io.datasets.Source) whose frames show their camera image as they are read."""
        import dataclasses

        def frames():
            for fr in source.frames():
                self.camera(fr.index, fr.image)
                yield fr

        return dataclasses.replace(source, frames=frames)

    def learning(self, index: int, mem) -> None:
        """While a map is learned: the map as it stands, every MAP_EVERY frames."""
        if index % MAP_EVERY == 0 and mem.episodic is not None:
            self.rec.set_time("frame", sequence=int(index))
            self.map(mem, static=False)
            self.last_map = int(index)

    def route(self, xy: np.ndarray, task: int | None = None, driven: np.ndarray | None = None) -> None:
        """A planned route (N x 2, map frame), on the `task` timeline when `task` is given; and
        the path driven along it."""
        if task is not None:
            self.rec.set_time("task", sequence=int(task))
        xy = np.asarray(xy, float).reshape(-1, 2)
        if len(xy) >= 2:
            self.rec.log("run/route", self.rr.LineStrips2D([xy[:, :2]], colors=[[40, 90, 230]], radii=0.04))
        if driven is not None and len(driven) >= 2:
            self.rec.log("run/driven", self.rr.LineStrips2D([np.asarray(driven, float)[:, :2]],
                                                            colors=[[230, 60, 40]], radii=0.03))

    def walls(self, world) -> None:
        """The simulator's walls (the occupied cells next to free ones), static."""
        occ = np.asarray(world.occupied, bool)
        free = ~occ
        edge = np.zeros_like(occ)
        edge[1:] |= free[:-1]
        edge[:-1] |= free[1:]
        edge[:, 1:] |= free[:, :-1]
        edge[:, :-1] |= free[:, 1:]
        r, c = np.nonzero(occ & edge)
        x0, _, _, y1 = world.extent
        res = world.resolution
        xy = np.column_stack((x0 + (c + 0.5) * res, y1 - (r + 0.5) * res))
        self.rec.log("map/walls", self.rr.Points2D(xy, colors=[[30, 30, 30]], radii=res / 2), static=True)

    def map(self, mem, static: bool = True) -> None:
        """The laser hits, places, edges and regions of `mem`."""
        rr, rec = self.rr, self.rec
        field = getattr(mem, "field_", None)
        if field is not None and len(field):
            rec.log("map/laser_hits", rr.Points2D((field.cells() + 0.5) * field.res_m, colors=[[60, 60, 60]],
                                                  radii=field.res_m / 2), static=static)
        if mem.episodic is None:
            return
        g = mem.to_networkx("episodic")
        ids = list(g.nodes)
        xy = np.array([[g.nodes[n]["x"], g.nodes[n]["y"]] for n in ids], float).reshape(-1, 2)
        sg = mem.to_networkx("semantic")
        region_label = {n: d.get("label") for n, d in sg.nodes(data=True)}
        colours = [_colour(region_label.get(g.nodes[n].get("region"))) for n in ids]
        rec.log("map/places", rr.Points2D(xy, colors=colours, radii=0.06), static=static)
        at = {n: i for i, n in enumerate(ids)}
        strips = [[xy[at[u]].tolist(), xy[at[v]].tolist()] for u, v in g.edges if u < v or not g.has_edge(v, u)]
        if strips:
            rec.log("map/edges", rr.LineStrips2D(strips, colors=[[120, 120, 200]], radii=0.01), static=static)
        rid = list(sg.nodes)
        if rid:
            rxy = np.array([[sg.nodes[n]["x"], sg.nodes[n]["y"]] for n in rid], float)
            labels = [sg.nodes[n].get("label") or "unlabelled" for n in rid]
            rec.log("map/regions", rr.Points2D(rxy, colors=[_colour(sg.nodes[n].get("label")) for n in rid],
                                               radii=0.2, labels=labels), static=static)

    def finish(self, mem) -> Path | None:
        rr, rec = self.rr, self.rec
        if self.est:
            rec.log("run/estimate_path", rr.LineStrips2D([self.est], colors=[[230, 60, 40]]), static=True)
        if self.truth:
            rec.log("run/truth_path", rr.LineStrips2D([self.truth], colors=[[40, 160, 60]]), static=True)
        if mem is not None:
            # a map that grew ends on the timeline (static data would hide its growth); a frozen
            # map (eval, navigate-bench) holds for the whole run
            if self.last_map is not None:
                self.rec.set_time("frame", sequence=max(self.last_map + 1, len(self.est)))
            self.map(mem, static=self.last_map is None)
        try:
            rec.flush()
            rec.disconnect()
        except RuntimeError as e:  # a viewer gone during the run: the run itself and its files stand
            log.warning("the rerun viewer went away: %s", " ".join(str(e).split())[:200])
        return self.path


def read_recording(path: str | Path, static: bool | None = None) -> dict[str, list]:
    """What an .rrd holds, by entity path: the rows of each component (for tests and checks);
    `static` True: only what was logged as static, False: only what is on a timeline."""
    from rerun.chunk import RrdReader

    out: dict[str, list] = {}
    for chunk in RrdReader(str(path)).store().stream().to_chunks():
        if static is not None and chunk.is_static != static:
            continue
        rb = chunk.to_record_batch()
        for name in rb.schema.names:
            if ":" in name and not name.startswith("rerun."):
                out.setdefault(f"{chunk.entity_path}:{name}", []).extend(rb.column(name).to_pylist())
    return out
