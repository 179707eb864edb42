"""info, export, plot and navigate: what a saved map holds, and what can be done with it."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from topomem.cli.common import console, fail, load_map, stdout
from topomem.cli.options import CONFIG, Options, command, json_flag, param
from topomem.memory import Memory


def register(app: typer.Typer) -> None:
    for f in (info, export, plot):
        app.command()(f)
    command(app, None,
            param("map_file", Path, typer.Argument(..., help="a map.db")),
            param("to", str, typer.Option(..., "--to", help="goal: a LABEL (label:NAME if it looks like the "
                                          "others), X,Y in metres (the place nearest it) or node:N (a place id)")),
            param("from_", Optional[str], typer.Option(None, "--from", help="start: X,Y (the place nearest it) or "
                                                       "node:N; default: the place the map last recognized")),
            json_flag("print the plan as JSON on stdout"),
            param("out", Optional[str], typer.Option(None, help="folder for route.png, the plan over the map")),
            param("undriven_penalty", float, typer.Option(1.5, help="cost per metre of a GWR edge the robot never "
                                                          "drove, relative to a driven metre (>= 1; inf leaves them "
                                                          "out)")),
            param("by", str, typer.Option("region", help="the places of a label: region (their SMN region's label) "
                                          "or place (their own)")),
            param("max_offset", float, typer.Option(2.0, "--max-offset", help="metres a --from or --to position "
                                                    "may lie from the nearest place of the map (beyond: no "
                                                    "route)")),
            CONFIG("JSON or YAML file of command options (docs/cli.md)"))(navigate)


def info(map_file: Path = typer.Argument(..., metavar="MAP", help="a map.db"),
         params: bool = typer.Option(False, "--params", help="also print every parameter (JSON)")) -> None:
    """What a map file holds, in a few lines (--params adds the parameters)."""
    mem = load_map(map_file, allow_empty=True)
    c = stdout
    labels = mem.label_names()
    shown = ", ".join(labels[:8]) + (f", ... ({len(labels)} in all)" if len(labels) > 8 else "")
    c.print(f"map {map_file}: {mem.n_frames_} frames learned, seed {mem.seed}, labels: {shown or 'none'}",
            highlight=False)
    w = mem.world_
    if w:
        c.print(f"learned from {w.get('source')}" + (f" (world {w['world']} seed {w['world_seed']})"
                                                      if "world_seed" in w else ""), highlight=False)
    if mem.episodic is not None:
        c.print(f"EPMN: {mem.episodic.n_nodes} places, {mem.episodic.n_edges} edges, "
                f"{len(mem.episodic.links_)} driven links, {mem.episodic.n_features} features", highlight=False)
        c.print(f"SMN: {mem.semantic.n_nodes} regions, {mem.semantic.n_edges} edges", highlight=False)
        if mem.loops.graph_.factors_:
            c.print(f"pose graph: {len(mem.loops.graph_.initial_)} places, {len(mem.loops.graph_.factors_)} factors, "
                    f"{mem.loops.n_closures_} loop closures", highlight=False)
    if params:
        c.print_json(json.dumps(mem.params.to_dict()))


def export(map_file: Path = typer.Argument(..., metavar="MAP", help="a map.db, or the run folder holding it"),
           fmt: str = typer.Option(..., "--format", metavar="tum|kitti|graphml|map_server",
                                   help="tum / kitti: the run's estimated trajectory and the true one where known "
                                   "(for evo); graphml: both layers; map_server: the laser hit grid as YAML + PGM"),
           out: str = typer.Option(..., metavar="PATH", help="a folder (tum, kitti, map_server) or a .graphml file")) -> None:
    """Write a map or its run in the field's formats (docs/ros.md)."""
    from topomem.io.export import FORMATS, export as do_export
    from topomem.io.store import MapFileError

    if fmt not in FORMATS:
        fail(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if not out.strip():
        fail("--out is empty: give a path")
    try:
        files = do_export(map_file, fmt, out)
    except (FileNotFoundError, ValueError, MapFileError) as e:
        fail(str(e))
    except OSError as e:
        fail(f"cannot write {e.filename or out}: {e.strerror or e}")
    stdout.print("wrote " + ", ".join(str(f) for f in files))


def plot(map_file: Path = typer.Argument(..., help="a map.db"),
         out: str = typer.Option(".", help="output folder")) -> None:
    """Draw a saved map: EPMN places and SMN regions."""
    from topomem.eval.plots import figure_run

    mem = load_map(map_file)
    if not out.strip():
        fail("--out is empty: give an output folder")
    g = mem.to_networkx()
    path = np.array([[d["x"], d["y"]] for _, d in g.nodes(data=True)])
    try:
        files = figure_run(mem, path, None, None, None, Path(out), title=str(map_file),
                           path_is="the places in the order they were made")
    except OSError as e:
        fail(f"cannot write to --out {out}: {e.strerror or e}")
    stdout.print("wrote " + ", ".join(str(f) for f in files))


def navigation_start(mem: Memory, text: Optional[str]):
    """--from: X,Y (the place nearest it) or node:N; without it, the place the memory last
    recognized, or the place nearest its last known pose when that place is gone."""
    from topomem.nav import parse_goal

    if text is None:
        last = mem.last_place()
        if last is not None:
            return last
        pose = mem.odometry.pose_[:2] if mem.last_odometry_ is not None else mem.last_position_
        if pose is None:
            fail("this map records no last pose: give --from X,Y")
        return (float(pose[0]), float(pose[1]))
    try:
        start = parse_goal(text)
    except ValueError as e:
        fail(f"bad --from {text!r}: {e}")
    if start["kind"] == "label":
        fail(f"bad --from {text!r}: give a position X,Y in metres or node:N")
    return start["place"] if start["kind"] == "place" else tuple(start["position"])


def navigate(o: Options) -> None:
    """Plan a route on a saved map to a label, a position or a place. Exit 1 when there is no route."""
    from topomem.nav import plan as make_plan

    map_file, to, from_, as_json, out = o.map_file, o.to, o.from_, o.as_json, o.out
    undriven_penalty, by, max_offset = o.undriven_penalty, o.by, o.max_offset
    if out is not None and not out.strip():
        fail("--out is empty: give an output folder")
    try:
        from topomem.nav import parse_goal

        goal = parse_goal(to)
    except ValueError as e:
        fail(f"bad --to {to!r}: {e}")
    if by not in ("region", "place"):
        fail(f"--by must be region or place, got {by!r}")
    if math.isnan(undriven_penalty) or undriven_penalty < 1.0:
        fail(f"--undriven-penalty must be a number >= 1 (inf leaves undriven edges out), got {undriven_penalty}")
    if math.isnan(max_offset) or max_offset < 0:
        fail(f"--max-offset must be a distance >= 0 in metres, got {max_offset}")
    mem = load_map(map_file)
    start = navigation_start(mem, from_)
    try:
        result = make_plan(mem, goal, start=start, undriven_penalty=undriven_penalty, by=by, max_offset_m=max_offset)
    except ValueError as e:
        fail(str(e))
    d = result.to_dict()
    if as_json:
        stdout.print_json(json.dumps(d))
    elif result.ok:
        undriven = sum(1 for a in result.actions if not a["driven"])
        stdout.print(f"route from place {result.start} to place {result.goal_place} "
                     f"(region {result.reached_label or 'unlabelled'}): {len(result.path)} places, "
                     f"{result.length_m:.2f} m, {len(result.actions) - undriven} steps on driven links, "
                     f"{undriven} never driven")
        for a in result.actions:
            if a["driven"]:
                how = (f"driven{' (reverse)' if a['reversed'] else ''}: ahead {a['dx_m']:+.2f} m, "
                       f"left {a['dy_m']:+.2f} m, turn {math.degrees(a['turn_rad']):+.0f} deg")
            else:
                how = f"never driven: face {math.degrees(a['bearing_rad']):+.0f} deg (map), straight"
            stdout.print(f"  {a['from']} -> {a['to']}  {a['distance_m']:.2f} m  {how}")
    if not as_json:
        for what, off in (("start", result.start_offset_m), ("goal", result.goal_offset_m)):
            if off is not None:
                stdout.print(f"the {what} position lies {off:.2f} m from its place")
    if out is not None:
        from topomem.eval.plots import figure_route

        try:
            Path(out).mkdir(parents=True, exist_ok=True)
            figure_route(mem, result, Path(out) / "route.png", title=str(map_file))
        except OSError as e:
            fail(f"cannot write to --out {out}: {e.strerror or e}")
        if not as_json:
            stdout.print(f"wrote {Path(out) / 'route.png'}")
    if not result.ok:
        if not as_json:
            console.print(f"[red]no route:[/red] {result.reason}", soft_wrap=True, highlight=False)
        raise typer.Exit(code=1)
