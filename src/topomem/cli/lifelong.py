"""lifelong: tour a world lap after lap, learning all the while, and score every lap (issue 11)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from topomem.cli.common import (check_camera, check_common, check_condition, check_out, check_rrd, console, fail,
                                finish_out, open_recorder, prepare_out, stdout)
from topomem.cli.options import CAMERA, CONFIG, FORCE, RRD, SENSORS, VIEW, Options, command, json_flag, param, seed


def register(app: typer.Typer) -> None:
    command(app, None,
            param("world", str, typer.Argument(..., help="sim:office[:seed=N], or a COLD folder (its map along its "
                                               "trajectory)")),
            param("laps", int, typer.Option(..., help="laps to tour")),
            param("conditions", str, typer.Option("cloudy,sunny,night", help="the light, one a lap, cycling "
                                                  "(comma-separated)")),
            param("odometry_noise", float, typer.Option(0.0, help="wheel-odometry drift level (0: the recorded "
                                                        "pose)")),
            param("change_at", Optional[int], typer.Option(None, help="after this lap a doorway closes and a new "
                                                           "room opens")),
            seed(0, "seed of the sensors, the odometry and the memory"),
            param("out", str, typer.Option(..., help="output folder: laps.csv, frames.csv, map.db, lifelong.json, "
                                           "figures/")),
            param("features", str, typer.Option("camera", help="camera (rendered images, random CNN) or cheap "
                                                "(a stand-in)")),
            param("resume", bool, typer.Option(False, "--resume", help="continue the run saved in --out from its "
                                               "last lap")),
            json_flag('print {"laps": [...], "change": {...}} on stdout'),
            CAMERA, FORCE, SENSORS, RRD, VIEW, CONFIG(), config="params")(lifelong)


def lifelong(o: Options) -> None:
    """Tour WORLD lap after lap, learning all the while, and score every lap (docs/lifelong.md)."""
    from contextlib import ExitStack

    from topomem.io.folderlock import FolderLocked, folder_lock
    from topomem.eval.lifelong import Lifelong, figure_laps

    conds = tuple(c.strip() for c in o.conditions.split(",") if c.strip())
    for c in conds:
        check_condition(c)
    check_common(o.seed, o.odometry_noise, "auto", o.sensors)
    check_camera(o.camera)
    check_out(o.out)
    check_rrd(o.rrd)
    out = o.out
    held = ExitStack()
    recorder = open_recorder(o.rrd, o.view, o.world)  # (a viewer that cannot start: refused before anything)

    def lock() -> None:
        try:
            Path(out).mkdir(parents=True, exist_ok=True)
            held.enter_context(folder_lock(out))
        except FolderLocked as e:
            fail(str(e))
        except OSError as e:
            fail(f"cannot write to --out {out}: {e.strerror or e}")

    with held:
        if o.resume:
            if not ((Path(out) / "lifelong.json").is_file() or (Path(out) / "map.db").is_file()):
                fail(f"--resume: {out} holds no lifelong.json to continue")
            if o.params_given:
                fail("--resume continues the saved run with its own memory parameters: give no params in --config")
            lock()
            try:
                run = Lifelong.load(out)
            except (FileNotFoundError, ValueError) as e:
                fail(str(e))
            from topomem.io.sensing import check_sensors

            given = dict(world=o.world, seed=o.seed, conditions=list(conds), odometry_noise=float(o.odometry_noise),
                         change_at=o.change_at, features=o.features, camera=o.camera,
                         sensors=check_sensors(o.sensors) or "camera+laser")
            check_resumed(run.params_dict(), given, o.given() | {"world"})
            try:
                run.extend(o.laps)
            except ValueError as e:
                fail(str(e))
            path = prepare_out(out, force=True)
        else:
            try:
                run = Lifelong(o.world, o.laps, conds, o.odometry_noise, o.change_at, o.seed, o.features,
                               params=o.memory_params if o.params_given else None, camera=o.camera,
                               sensors=o.sensors)
            except (FileNotFoundError, ValueError) as e:
                fail(str(e))
            lock()
            path = prepare_out(out, o.force)
            for name in ("laps.csv", "frames.csv", "lifelong.json"):
                (path / name).unlink(missing_ok=True)
        try:
            quiet = bool(o.ctx.find_root().params.get("quiet")) if o.ctx is not None else False
            lifelong_laps(run, path, out, o.world, o.as_json, figure_laps, recorder,
                          progress=not (o.as_json or quiet), quiet=quiet)  # (-q, --json: no progress bar)
        finally:
            if recorder is not None:
                recorder.finish(run.memory_)


def check_resumed(saved: dict, given: dict, explicit: set[str]) -> None:
    """--resume continues the saved run as it was: WORLD, and every run option given (on the
    command line or in --config), must be the saved one."""
    flags = {"world": "WORLD", "seed": "--seed", "conditions": "--conditions", "odometry_noise": "--odometry-noise",
             "change_at": "--change-at", "features": "--features", "camera": "--camera", "sensors": "--sensors"}
    for key, flag in flags.items():
        if key not in explicit:
            continue
        if given[key] != saved[key]:
            shown = ",".join(saved[key]) if key == "conditions" else saved[key]
            fail(f"--resume: {flag} differs from the saved run's ({shown}); resume with the saved run's "
                 f"options, or start a new run in another folder")


def lifelong_laps(run, path: Path, out: str, world: str, as_json: bool, figure_laps, recorder=None,
                  progress: bool = True, quiet: bool = False) -> None:
    """Run the laps into `path`, printing a line a lap (not when `quiet`; and with `progress` a bar
    of the lap's frames), then the summary."""
    import sqlite3

    from topomem.io.folderlock import FolderLocked

    def show(row: dict) -> None:
        if quiet:  # (-q: errors only)
            return
        lab = "n/a" if row["label_accuracy"] is None else f"{100 * row['label_accuracy']:.1f} %"
        console.print(f"lap {row['lap']} ({row['condition']}): {row['episodic_nodes']} places, {row['semantic_nodes']} "
                      f"regions, {100 * row['accuracy_0.1m']:.1f} % within 0.1 m, labels {lab}, "
                      f"{row['ms_per_frame_median']:.2f} ms/frame median", highlight=False)

    from topomem.eval.lifelong_progress import lap_progress

    try:
        with lap_progress(console, show=progress) as (started, framed):  # the frames of the lap being run
            hooks = [h for h in (framed, None if recorder is None else (lambda k: live(recorder, run, k))) if h]
            on_frame = None if not hooks else (lambda k: [h(k) for h in hooks])
            result = run.run(path, on_lap=show, on_lap_start=started, on_frame=on_frame)
        (path / "result.json").write_text(json.dumps(result, indent=1))
        figure_laps(result["laps"], path / "figures" / "lifelong.png", title=f"{world}: {run.lap_} laps")
    except FolderLocked as e:
        fail(str(e))
    except OSError as e:
        fail(f"cannot write {e.filename or out}: {e.strerror or e} (the last lap saved is kept: --resume continues)")
    except sqlite3.Error as e:
        fail(f"cannot write {path / 'map.db'}: {e} (the last lap saved is kept: --resume continues)")
    except ValueError as e:
        fail(str(e))
    finish_out(path)
    if as_json:
        stdout.print_json(json.dumps(result))
    else:
        ch = result["change"]
        if ch is not None:
            stdout.print(f"change after lap {ch['change_at']}: new room labelled right on "
                         f"{ch['new_room_label_accuracy']} of its frames at the last lap; learned in "
                         f"{ch['laps_to_learn_new_room']} laps; {ch['stale_places_left']} stale places left; "
                         f"forgotten in {ch['laps_to_forget']} laps")
        stdout.print(f"wrote {out}/laps.csv, frames.csv, result.json, map.db, figures/lifelong.png")


def live(recorder, run, k: int) -> None:
    """Frame `k` of a lifelong run to the rerun recorder: the memory's estimate and particles,
    and the map as it grows."""
    mem = run.memory_
    xy = mem.odometry.pose_[:2] if mem.last_odometry_ is not None else mem.last_position_
    if xy is not None:
        recorder.pose(k, xy, mem)
    recorder.learning(k, mem)
