"""demo, map and eval: learn a run and score it, or localize another run on a saved map."""

from __future__ import annotations

from pathlib import Path

import typer

from topomem.cli.common import (check_camera, check_common, check_condition, check_odometry, fail, load_map,
                                prepare_out, stdout)
from topomem.cli.options import BAG, CAMERA, CONFIG, FORCE, RRD, SENSORS, VIEW, Options, command, param, seed
from topomem.cli.runs import RunSpec, print_table, run_into


def _topics(o: Options) -> dict:
    return dict(odom_topic=o.odom_topic, image_topic=o.image_topic, scan_topic=o.scan_topic, label_topic=o.label_topic,
                odom_frame=o.odom_frame, base_frame=o.base_frame, truth=o.truth)


def register(app: typer.Typer) -> None:
    command(app, None,
            param("out", str, typer.Option("topomem-demo", help="output folder")),
            seed(0, "seed of the office, sensors and memory"),
            CAMERA, FORCE, CONFIG(), config="params")(demo)
    command(app, "map",
            param("source", str, typer.Argument(..., help="COLD folder, CARMEN log, ROS bag, or sim:office[:laps=N]")),
            param("out", str, typer.Option(..., help="output folder")),
            CONFIG(),
            param("condition", str, typer.Option("cloudy", help="simulated light: cloudy, sunny or night")),
            param("odometry_noise", float, typer.Option(0.0, help="simulated wheel-odometry drift level "
                                                        "(0 = recorded pose)")),
            param("features", str, typer.Option("auto", help="auto, camera, laser, both, hog or gist")),
            *BAG, RRD, VIEW,
            seed(0, "seed"), CAMERA, FORCE, SENSORS, config="params")(map_cmd)
    command(app, "eval",
            param("source", str, typer.Argument(..., help="the run to localize")),
            param("map_file", Path, typer.Option(..., "--map", help="a map.db written by `topomem map`")),
            param("out", str, typer.Option(..., help="output folder")),
            param("condition", str, typer.Option("cloudy", help="simulated light")),
            param("odometry_noise", float, typer.Option(0.0, help="simulated odometry drift level")),
            param("features", str, typer.Option("auto", help="auto, camera, laser, both, hog or gist")),
            param("start", str, typer.Option("known", help="known: the run starts at its true pose; unknown: its "
                                             "odometry is moved by a seeded random rigid transform and only the "
                                             "images can place it")),
            *BAG, RRD, VIEW,
            seed(1, "seed of this run's sensor noise and of the unknown start"),
            CAMERA, SENSORS, CONFIG("JSON or YAML file of command options (the memory parameters are the map's; docs/cli.md)"))(eval_cmd)


def demo(o: Options) -> None:
    """The built-in office, end to end: map it, score it, write map.db, metrics.json, frames.csv, figures."""
    check_common(o.seed, 0.0, "auto")
    check_camera(o.camera)
    path = prepare_out(o.out, o.force)
    print_table(run_into(path, "sim:office:laps=2", o.memory_params, RunSpec(seed=o.seed, camera=o.camera)))
    stdout.print(f"wrote {o.out}/map.db, metrics.json, frames.csv, figures/")


def map_cmd(o: Options) -> None:
    """One learning pass over SOURCE, then the paper's scoring pass (SPEC 5)."""
    check_condition(o.condition)
    check_odometry(o.odometry, o.rrd)
    check_common(o.seed, o.odometry_noise, o.features, o.sensors)
    check_camera(o.camera)
    path = prepare_out(o.out, o.force)
    spec = RunSpec(seed=o.seed, condition=o.condition, odometry_noise=o.odometry_noise, features=o.features,
                   topics=_topics(o), camera=o.camera, sensors=o.sensors, odometry=o.odometry, rrd=o.rrd,
                   view=o.view)
    print_table(run_into(path, o.source, o.memory_params, spec))


def eval_cmd(o: Options) -> None:
    """Localize another run against a saved map, without learning."""
    check_condition(o.condition)
    check_odometry(o.odometry, o.rrd)
    check_common(o.seed, o.odometry_noise, o.features, o.sensors)
    check_camera(o.camera)
    if o.start not in ("known", "unknown"):
        fail(f"unknown --start {o.start!r}: use known or unknown")
    mem = load_map(o.map_file)
    path = prepare_out(o.out, writes_map=False)
    spec = RunSpec(seed=o.seed, condition=o.condition, odometry_noise=o.odometry_noise, features=o.features,
                   topics=_topics(o), start=o.start, camera=o.camera, sensors=o.sensors, odometry=o.odometry,
                   rrd=o.rrd, view=o.view)
    print_table(run_into(path, o.source, mem.params, spec, mem=mem))
