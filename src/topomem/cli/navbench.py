"""navigate-bench: learn a world, then drive seeded tasks closed loop (issue 10)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.progress import Progress

from topomem.cli.common import check_camera, check_common, check_out, check_rrd, console, fail, open_recorder, stdout
from topomem.cli.options import CAMERA, CONFIG, RRD, SENSORS, VIEW, Options, command, json_flag, param, seed

MAX_TASKS = 10_000


def register(app: typer.Typer) -> None:
    command(app, "navigate-bench",
            param("world", str, typer.Argument(..., help="sim:office[:seed=K] or a COLD folder with map/ and "
                                               "align.json")),
            param("tasks", int, typer.Option(..., "--tasks", help="number of seeded (start, goal label) tasks")),
            seed(0, "seed of the tasks and of the sensors' noise"),
            param("odometry_noise", float, typer.Option(0.0, help="wheel-odometry drift level while driving "
                                                        "(0..100)")),
            param("behaviours", Optional[Path], typer.Option(None, help="JSON or YAML table: region label -> "
                                                             "behaviour")),
            param("radius", float, typer.Option(0.1, help="the robot's radius, m: closer to a wall is a collision")),
            json_flag("print the result as JSON on stdout"),
            param("out", Optional[str], typer.Option(None, help="folder for routes.png (planned and driven "
                                                     "routes)")),
            CAMERA, SENSORS, RRD, VIEW, CONFIG("JSON or YAML file of command options (docs/cli.md)"))(navigate_bench_cmd)


def navigate_bench_cmd(o: Options) -> None:
    """Learn WORLD from its exploration run, then drive N seeded tasks closed loop: success_rate,
    length_ratio, collisions, replans, ms_per_step."""
    from topomem.nav.behaviours import BehaviourTable
    from topomem.nav.bench import learn_world, navigate_bench

    if not 1 <= o.tasks <= MAX_TASKS:
        fail(f"--tasks must be 1..{MAX_TASKS}, got {o.tasks}")
    check_common(o.seed, o.odometry_noise, "auto", o.sensors)
    check_camera(o.camera)
    if not (math.isfinite(o.radius) and 0.0 < o.radius <= 1.0):
        fail(f"--radius must be a number of metres in (0, 1], got {o.radius}")
    check_out(o.out)
    check_rrd(o.rrd)
    table = None
    if o.behaviours is not None:
        try:
            table = BehaviourTable.load(o.behaviours)
        except (FileNotFoundError, ValueError) as e:
            fail(str(e))
    recorder = open_recorder(o.rrd, o.view, o.world)
    try:
        with Progress(console=console, transient=True) as bar:
            t = bar.add_task(f"learning {o.world}", total=None)
            learned = learn_world(o.world, camera=o.camera, sensors=o.sensors)
            bar.update(t, visible=False)
            t = bar.add_task(f"driving {o.tasks} tasks", total=o.tasks)
            result, outcomes, learned = navigate_bench(o.world, o.tasks, seed=o.seed, odometry_noise=o.odometry_noise,
                                                       radius_m=o.radius, behaviours=table, world=learned,
                                                       progress=lambda k: bar.advance(t, k), sensors=o.sensors)
    except (FileNotFoundError, ValueError) as e:
        fail(str(e))
    record(recorder, learned, outcomes)
    if o.out is not None:
        from topomem.nav.figures import figure_navigation

        try:
            Path(o.out).mkdir(parents=True, exist_ok=True)
            figure_navigation(learned, outcomes, Path(o.out) / "routes.png", table,
                              title=f"{learned.name}: {o.tasks} tasks, odometry noise {o.odometry_noise:g}")
        except OSError as e:
            fail(f"cannot write to --out {o.out}: {e.strerror or e}")
    if o.as_json:
        stdout.print_json(json.dumps(result))
        return
    lr = result["length_ratio"]
    stdout.print(f"{result['world']}: {result['tasks']} tasks, odometry noise {o.odometry_noise:g}: "
                 f"success {100 * result['success_rate']:.1f} %, length ratio "
                 f"{'n/a' if lr is None else f'{lr:.3f}'}, {result['collisions']} collisions, "
                 f"{result['replans']} replans, {result['ms_per_step']:.2f} ms per step (controller)")
    for f in result["failures"]:
        stdout.print(f"  task {f['task']} (goal {f['goal']}): {f['reason']}")


def record(recorder, learned, outcomes) -> None:
    """The learned map, the world's walls and, per task (the `task` timeline), the routes planned
    and the path driven, to the rerun recorder (None: nothing)."""
    if recorder is None:
        return
    recorder.walls(learned.world)
    for k, oc in enumerate(outcomes):
        for r in oc.routes or [np.zeros((0, 2))]:
            recorder.route(r, task=k, driven=oc.truth)
    recorder.finish(learned.memory)
