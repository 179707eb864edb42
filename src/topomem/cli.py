"""The `topomem` command line: demo, map, eval, info, plot, navigate, navigate-bench, lifelong."""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import sys
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from topomem import __version__
from topomem.memory import Memory
from topomem.params import MemoryParams

app = typer.Typer(add_completion=False, help="topomem: a lifelong topological memory for mobile robots.",
                  rich_markup_mode=None,
                  no_args_is_help=True)
console = Console(stderr=True, emoji=False)
stdout = Console(emoji=False, soft_wrap=True)
log = logging.getLogger("topomem")


def _help_metavariables() -> None:
    """Help with SOURCE-style metavariables (an option's metavar, else its name in capitals) and
    flags without a value placeholder, instead of typer's `<str>` / `<bool>` type names."""
    from typer import core

    arg, opt = getattr(core, "TyperArgument", None), getattr(core, "TyperOption", None)
    if arg is None or opt is None or not hasattr(opt, "display_type_rich"):
        return
    arg.display_type_rich = lambda self, ctx: None
    arg.display_name_raw = property(lambda self: self.metavar or (self.name or "").upper())
    arg._usage_display_name = lambda self: (self.display_name_raw if self.required else f"[{self.display_name_raw}]") \
        + ("..." if self.nargs != 1 else "")

    def option_type(self, ctx):
        if self.metavar is not None:
            return self.metavar
        if self.is_flag or self.count:
            return None
        return (self.name or "").upper()

    opt.display_type_rich = option_type


_help_metavariables()


def _version(value: bool) -> None:
    if value:
        stdout.print(f"topomem {__version__}")
        raise typer.Exit()


@app.callback()
def _global(ctx: typer.Context,
            version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                         help="print the version and exit"),
            verbose: int = typer.Option(0, "--verbose", "-v", count=True, help="more messages (-vv: debugging)"),
            quiet: bool = typer.Option(False, "--quiet", "-q", help="errors only"),
            key: Optional[str] = typer.Option(None, "--key", help="sign the maps written and refuse maps not "
                                              "signed with this key (default: $TOPOMEM_MAP_KEY; none: no signatures)")) -> None:
    """topomem: a lifelong topological memory for mobile robots."""
    from topomem.io.signing import set_default_key

    level = logging.ERROR if quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbose, 2)]
    logger = logging.getLogger("topomem")
    logger.setLevel(level)
    if not any(getattr(h, "_topomem", False) for h in logger.handlers):
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(message)s"))
        handler._topomem = True
        logger.addHandler(handler)
    for h in logger.handlers:
        if getattr(h, "_topomem", False):
            h.stream = sys.stderr  # the stream of this invocation (a test runner swaps it)
    set_default_key(key)
    ctx.call_on_close(lambda: set_default_key(None))  # for this command only (several may run in one process)


def _fail(msg: str) -> None:
    from rich.markup import escape

    msg = " ".join(str(msg).split())  # one line, whatever the message held
    console.print(f"[red]error:[/red] {escape(msg)}", soft_wrap=True, markup=True, highlight=False)
    raise typer.Exit(code=2)


def _load_params(config: Optional[Path]) -> MemoryParams:
    from topomem.io.untrusted import load_tree

    if config is None:
        return MemoryParams()
    if not config.is_file():
        _fail(f"config file not found: {config}")
    try:  # size, depth, aliases and key types bounded (topomem.io.untrusted)
        data = load_tree(config, "config")
    except (ValueError, FileNotFoundError) as e:
        _fail(f"bad config {config}: {str(e).removeprefix(str(config) + ': ')}")
    if isinstance(data, dict) and "params" in data:
        data = data["params"]
    if not isinstance(data, dict):
        _fail(f"bad config {config}: expected a mapping of parameter names to values, got {type(data).__name__}")
    try:
        params = MemoryParams.from_dict(data)
        params.validate()
    except (ValueError, TypeError) as e:
        _fail(f"bad config {config}: {e}")
    return params


FEATURES = ("auto", "camera", "laser", "both")
MAX_ODOMETRY_NOISE = 100.0
INCOMPLETE = "INCOMPLETE"  # present while a command writes its output folder


def _check_common(seed: int, odometry_noise: float, features: str, sensors: str | None = None) -> None:
    """Options shared by map and eval, checked before anything runs."""
    from topomem.io.sensing import SENSORS, check_features

    if sensors is not None and sensors not in SENSORS:
        _fail(f"--sensors must be one of {', '.join(SENSORS)}, got {sensors!r}")
    try:
        check_features(sensors, features)
    except ValueError as e:
        _fail(str(e))
    if seed < 0:
        _fail(f"--seed must be an integer >= 0, got {seed}")
    if not (math.isfinite(odometry_noise) and 0 <= odometry_noise <= MAX_ODOMETRY_NOISE):
        _fail(f"--odometry-noise must be a number in [0, {MAX_ODOMETRY_NOISE:g}], got {odometry_noise}")
    if features not in FEATURES:
        _fail(f"--features must be one of {', '.join(FEATURES)}, got {features!r}")


def _prepare_out(out: str, force: bool = False, writes_map: bool = True) -> Path:
    """The output folder, created and marked INCOMPLETE until the command finishes. A folder that
    holds a map.db is not overwritten without --force (eval never overwrites a map's folder)."""
    if not out.strip():
        _fail("--out is empty: give an output folder")
    path = Path(out)
    if path.exists() and not path.is_dir():
        _fail(f"--out {out} exists and is not a folder")
    _BEFORE[path] = _listing(path) if path.is_dir() else None
    if (path / "map.db").exists():
        if not writes_map:
            _fail(f"--out {out} holds a map.db: write the evaluation to another folder")
        if not force:
            _fail(f"--out {out} already holds a map.db: choose another folder, or give --force to replace it")
    try:
        path.mkdir(parents=True, exist_ok=True)
        (path / INCOMPLETE).write_text("topomem is writing this folder; if this file remains, the run was "
                                       "interrupted and the other files here are not a complete result.\n")
    except OSError as e:
        _fail(f"cannot write to --out {out}: {e.strerror or e}")
    return path


_BEFORE: dict[Path, dict | None] = {}  # what each output folder held before the command


def _listing(path: Path) -> dict:
    return {e.name: e.stat().st_mtime_ns for e in os.scandir(path)}


def _finish_out(path: Path) -> None:
    (path / INCOMPLETE).unlink(missing_ok=True)


def _undo_untouched(path: Path) -> None:
    """A command that failed before writing anything leaves the folder as it found it; one that
    wrote something leaves the INCOMPLETE marker."""
    before = _BEFORE.pop(path, None)
    try:
        now = _listing(path)
        now.pop(INCOMPLETE, None)
        if now == (before or {}):
            (path / INCOMPLETE).unlink(missing_ok=True)
            if before is None:
                path.rmdir()
    except OSError:
        pass


def _run_into(out: Path, *args, **kwargs) -> dict:
    """`_run`, with file-system errors as one-line errors; the folder stays INCOMPLETE on failure."""
    import sqlite3

    try:
        try:
            result = _run(*args, **kwargs)
        except OSError as e:
            _fail(f"cannot write {e.filename or out}: {e.strerror or e} (a map.db already there is kept)")
        except sqlite3.Error as e:  # (a full disk while the map is written: the old map.db stays)
            _fail(f"cannot write {out / 'map.db'}: {e} (a map.db already there is kept)")
    except BaseException:
        _undo_untouched(out)
        raise
    _finish_out(out)
    _BEFORE.pop(out, None)
    return result


def _run(source_spec: str, out: Path, params: MemoryParams, seed: int, condition: str, odometry_noise: float,
         features: str, mem: Memory | None = None, topics: dict | None = None, start: str = "known",
         camera: str = "easy", sensors: str | None = None, odometry: str = "recorded",
         rrd: str | None = None) -> dict:
    from topomem.io.datasets import open_source
    from topomem.eval.metrics import (CsvStream, Featurizer, inference_pass, learn_pass, map_ate, memory_timing, node_truth,
                          read_columns, timing)
    from topomem.eval.plots import figure_localization, figure_run

    topics = {k: v for k, v in (topics or {}).items() if v is not None}
    world_note = None
    if mem is not None and source_spec.startswith("sim:"):
        source_spec, world_note = _map_world(source_spec, mem)
        if world_note:
            log.warning(world_note)
    if mem is not None:  # a bag's scans are resampled to the map's field of view
        topics["laser_fov_deg"] = mem.params.localizer.laser_fov_deg
    try:
        source = open_source(source_spec, condition=condition, odometry_noise=odometry_noise, seed=seed, topics=topics,
                             camera=camera)
    except (FileNotFoundError, ValueError, ImportError) as e:
        _fail(str(e))
    bag_only = sorted(k for k in ("truth", "odom_frame", "base_frame") if k in topics)
    if source.kind != "rosbag" and bag_only:
        _fail(f"--{bag_only[0].replace('_', '-')} applies to ROS bags; {source.name} is a {source.kind} source")
    from topomem.io.sensing import with_sensors

    # --sensors camera: the frames lose their scans before anything reads them
    source, sensor_use = with_sensors(source, sensors)
    learning = mem is None
    recorder = None
    if rrd is not None:
        from topomem.eval.view import Recorder

        try:
            recorder = Recorder(rrd, name=source.name)
        except ImportError as e:
            _fail(str(e))
        except (RuntimeError, OSError) as e:  # rerun reports a file it cannot create as RuntimeError
            _fail(f"cannot write --rrd {rrd}: {e}")
    fov = source.info.get("laser_fov_deg")
    if learning and fov is not None and fov != params.localizer.laser_fov_deg:
        # the bag's own scan geometry (docs/ros.md); the map keeps it for later runs
        params = dataclasses.replace(params, localizer=dataclasses.replace(params.localizer, laser_fov_deg=fov))
        log.info("laser_fov_deg %g: the bag's own scans (the map keeps it)", fov)
    has_truth = source.kind != "rosbag" or source.info.get("ground_truth") is not None
    # a bag with separate truth, its odometry recorded: the odometry is fed as the trusted pose
    trusted = odometry == "recorded" and source.kind == "rosbag" and has_truth
    if learning:
        mem = Memory(params, seed=seed)
        mem.world_ = _world_of(source_spec, source.kind, seed)
    # the CNN weights belong to the map: a run localized against it must see through the same ones
    featurizer = Featurizer(features, seed=mem.seed)
    # the localizer runs whenever the odometry is not the recorded pose
    use_odo = odometry_noise > 0 or start == "unknown" or odometry == "wheel"
    out.mkdir(parents=True, exist_ok=True)
    learned = None
    # streaming: growth.csv and frames.csv get their rows as the frames are made
    growth = CsvStream(out / "growth.csv", ["frame", "episodic_nodes", "semantic_nodes"]) if learning else None
    try:
        with Progress(console=console, transient=True) as bar:
            if learning:
                task = bar.add_task(f"learning {source.name}", total=source.n_frames)
                learned = learn_pass(mem, source, featurizer, use_odo, progress=lambda k: bar.advance(task, k),
                                     growth=lambda i, e, s: growth.write((i, e, s)), trusted_odometry=trusted)
                growth.close()
            task = bar.add_task(f"scoring {source.name}", total=source.n_frames)
            truth = node_truth(learned) if (learned and use_odo) else None
            metrics, _ = inference_pass(mem, source, learned, featurizer, use_odo, truth,
                                        progress=lambda k: bar.advance(task, k), start=start, seed=seed,
                                        rows_csv=out / "frames.csv", trusted_odometry=trusted,
                                        on_row=None if recorder is None else (lambda row: recorder.frame(row, mem)))
    except ValueError as e:
        _fail(str(e))
    finally:
        if growth is not None:
            growth.close()
        if learned is not None:
            learned.records.close()
    result = {
        "source": source.name,
        "kind": source.kind,
        "frames": metrics["frames"],
        "epmn": metrics["epmn"],
        "smn": metrics["smn"],
        "localization": metrics["localization"],
        # learning: sensors, features and both layers; eval: sensors, features and localization
        "timing": {**timing(learned.ms_per_frame), **memory_timing(learned)} if learned else metrics["timing"],
        "condition": condition,
        "camera": camera,
        "odometry_noise": odometry_noise,
        "sensors": sensor_use.name or sensors,
        "scored_against": "ground truth node positions" if use_odo else "input positions",
        "odometry": odometry,
        "ground_truth": _truth_of(source),
        "world": {"source": source_spec, "from_map": world_note is not None},
        "reference_topomap_nodes": source.info.get("reference_nodes"),
        "params": mem.params.to_dict(),
        "seed": seed,
        "version": __version__,
    }
    if truth is not None:
        result["epmn"]["map_ate_m"] = map_ate(mem, truth)
    if trusted:
        result["scored_against"] = "ground truth (the recorded pose fed as trusted)"
    if not has_truth:
        _without_truth(result, mem)
        conf = read_columns(out / "frames.csv", ("confidence",))["confidence"]
        result["localization"]["confidence_median"] = float(np.median(conf)) if conf.size else None
    from topomem.io.export import ape_rmse, read_frames_csv, write_tum

    ftimes, est_traj, true_traj = read_frames_csv(out / "frames.csv")
    write_tum(out / "trajectory.tum", ftimes, est_traj)  # for evo_ape / evo_rpe
    if recorder is not None:
        for index, image, _ in (learned.snapshots if learned else []):
            recorder.snapshot(index, image)
        recorder.finish(mem)
    if has_truth:
        write_tum(out / "truth.tum", ftimes, true_traj)
        if len(ftimes) >= 3:  # evo_ape tum truth.tum trajectory.tum -a reports the same rmse
            result["localization"]["ape_rmse_m"] = ape_rmse(est_traj, true_traj)
    if learning:
        mem.save(out / "map.db")
    (out / "metrics.json").write_text(json.dumps(result, indent=2))
    cols = read_columns(out / "frames.csv", ("true_x", "true_y", "est_x", "est_y", "odom_x", "odom_y", "localized"))
    path = np.column_stack((cols["true_x"], cols["true_y"]))
    if learned and learned.snapshots:
        from topomem.eval.plots import figure_camera_strip

        (out / "figures").mkdir(parents=True, exist_ok=True)
        figure_camera_strip([s[1] for s in learned.snapshots], out / "figures" / "camera_strip.png",
                            [f"frame {s[0]}: {s[2]}" for s in learned.snapshots])
    figure_run(mem, path, source.world, learned.nodes_over_time if learned else None,
               learned.tqe_over_time if learned else None, out / "figures", title=source.name,
               to_world=source.to_world)
    if use_odo:
        figure_localization(mem, cols, source.world, out / "figures" / "localization.png",
                            title=f"{source.name}: odometry noise {odometry_noise}, start {start}",
                            to_world=source.to_world)
    return result


def _world_of(spec: str, kind: str, seed: int) -> dict:
    """What a map remembers of where it was learned: the source, and for a simulated world its
    name and seed (a `seed=` option, else --seed, as sources.open_source builds it)."""
    out = {"source": spec, "kind": kind}
    if spec.startswith("sim:"):
        parts = spec.split(":")
        opts = dict(p.split("=", 1) for p in parts[2:] if "=" in p)
        out["world"] = parts[1]
        try:
            out["world_seed"] = int(opts.get("seed", seed))
        except ValueError:
            pass
    return out


def _map_world(spec: str, mem: Memory) -> tuple[str, str | None]:
    """A `sim:` source to localize against `mem`: the map's own world (its seed) unless the
    spec names a seed; and the line that says so (None when nothing was changed)."""
    w = mem.world_ or {}
    parts = spec.split(":")
    if any(p.strip().startswith("seed=") for p in parts[2:]):
        return spec, None
    if w.get("kind") != "sim" or w.get("world") != parts[1] or not isinstance(w.get("world_seed"), int):
        return spec, None
    ws = w["world_seed"]
    return (f"{spec}:seed={ws}", f"note: {spec} is localized in the map's world ({parts[1]} seed {ws}); "
            f"give {spec}:seed=N for another")


def _truth_of(source) -> str | None:
    """Where the scores' ground truth comes from (None: the source has none)."""
    if source.kind == "rosbag":
        return source.info.get("ground_truth")
    return {"sim": "the simulator's true pose", "carmen": "the log's corrected poses (FLASER)"}.get(
        source.kind, "the dataset's poses")


_NEED_TRUTH = ("position_error_m", "accuracy_0.1m_on_map", "on_map_share", "place_within_0.1m_share", "map_ate_m")
_LOC_NEED_TRUTH = ("accuracy_0.25m", "accuracy_0.5m", "median_error_m", "odometry_median_error_m",
                   "relocalized_after_frames", "false_localized_share", "accuracy_0.5m_on_map")


def _without_truth(result: dict, mem: Memory) -> None:
    """No ground truth: no position score (it would be the input against itself); what can be
    known without it stays: share localized, loop closures, scan matches, labels."""
    e = result["epmn"]
    for k in list(e):
        if k in _NEED_TRUTH or k.startswith("accuracy_0"):
            e[k] = None
    loc = result["localization"]
    for k in _LOC_NEED_TRUTH:
        if k in loc:
            loc[k] = None
    loc["loop_closures"] = int(mem.loops.n_closures_)
    loc["scan_corrections"] = int(mem.odometry.n_hit_matches_)
    result["scored_against"] = "nothing: the source has no ground truth (give --truth TOPIC or FILE.tum)"


def _check_condition(condition: str) -> None:
    if condition not in ("cloudy", "sunny", "night"):
        _fail(f"unknown condition {condition!r}: use cloudy, sunny or night")


def _load_map(map_file: Path, allow_empty: bool = False) -> Memory:
    from topomem.io.store import MapFileError

    try:
        mem = Memory.load(map_file)
    except MapFileError as e:
        _fail(str(e))
    if mem.episodic is None and not allow_empty:
        _fail(f"{map_file} holds an empty map")
    return mem


def _print_table(result: dict) -> None:
    t = Table(title=f"topomem: {result['source']} ({result['frames']} frames)")
    t.add_column("layer")
    t.add_column("nodes", justify="right")
    t.add_column("edges", justify="right")
    t.add_column("TQE", justify="right")
    t.add_column("accuracy", justify="right")
    e, s = result["epmn"], result["smn"]
    t.add_row("EPMN places", str(e["nodes"]), str(e["edges"]), f"{e['tqe']:.4f}",
              "n/a (no ground truth)" if e["accuracy_0.1m"] is None else f"{100 * e['accuracy_0.1m']:.1f} % within 0.1 m")
    acc = "n/a (no labels)" if s["label_accuracy"] is None else f"{100 * s['label_accuracy']:.1f} % labels"
    t.add_row("SMN regions", str(s["nodes"]), str(s["edges"]), f"{s['tqe']:.4f}", acc)
    stdout.print(t)
    if e.get("accuracy_0.1m_on_map") is not None and e["on_map_share"] < 1.0:
        stdout.print(f"on the map (a place within 0.5 m): {100 * e['on_map_share']:.1f} % of frames, "
                                   f"{100 * e['accuracy_0.1m_on_map']:.1f} % of those within 0.1 m")
    loc = result.get("localization")
    if loc and result.get("ground_truth") is None:
        stdout.print(f"no ground truth: {100 * loc['localized_share']:.1f} % of frames localized, "
                     f"{loc.get('loop_closures', 0)} loop closures, {loc.get('scan_corrections', 0)} corrections by "
                     f"old laser hits (give --truth TOPIC or FILE.tum to score)")
    elif loc and (result.get("odometry_noise", 0) > 0 or result.get("odometry") == "wheel") or \
            (loc and loc.get("start") == "unknown"):
        rel = loc["relocalized_after_frames"]
        stdout.print(f"localization: {100 * loc['accuracy_0.25m']:.1f} % within 0.25 m, median {loc['median_error_m']:.3f} m "
                     f"(raw odometry {loc['odometry_median_error_m']:.2f} m); "
                     + ("never relocalized" if rel is None else f"relocalized after {rel} frames"))
    stdout.print(f"time per frame: median {result['timing']['ms_per_frame_median']:.2f} ms, "
                    f"p99 {result['timing']['ms_per_frame_p99']:.2f} ms (sensors, features, both layers)")
    if "memory_ms_per_frame_median" in result["timing"]:
        tm = result["timing"]
        stdout.print(f"the memory alone: median {tm['memory_ms_per_frame_median']:.2f} ms, p99 "
                     f"{tm['memory_ms_per_frame_p99']:.2f} ms per frame; {tm['memory_s_total']:.1f} s of the "
                     f"{tm['learning_s_total']:.1f} s learning pass")


# bag topics, shared by map and eval
ODOM_TOPIC = typer.Option(None, help="bag topic of nav_msgs/Odometry (default: the first)")
IMAGE_TOPIC = typer.Option(None, help="bag topic of sensor_msgs/Image or CompressedImage")
SCAN_TOPIC = typer.Option(None, help="bag topic of sensor_msgs/LaserScan")
LABEL_TOPIC = typer.Option(None, help="bag topic of std_msgs/String place labels")
ODOM_FRAME = typer.Option(None, metavar="FRAME", help="odometry from /tf: the odom frame (default: found on /tf)")
BASE_FRAME = typer.Option(None, metavar="FRAME", help="odometry from /tf: the robot's base frame (default: found)")
TRUTH = typer.Option(None, metavar="TOPIC|FILE.tum", help="ground truth for the scores: a bag's pose or odometry "
                     "topic, or a TUM file (scoring only, never fed to the memory)")
RRD = typer.Option(None, metavar="FILE.rrd", help="record the run for the rerun viewer (needs the view extra)")
ODOMETRY = typer.Option("recorded", metavar="recorded|wheel", help="recorded: the pose is trusted (the paper's "
                        "protocol); wheel: it is the robot's drifting odometry, corrected by the localizer")


def _check_odometry(odometry: str, rrd: Optional[str] = None) -> None:
    if odometry not in ("recorded", "wheel"):
        _fail(f"--odometry must be recorded or wheel, got {odometry!r}")
    if rrd is not None and (not rrd.strip() or not Path(rrd).resolve().parent.is_dir() or Path(rrd).is_dir()):
        _fail(f"--rrd {rrd!r}: give a file in an existing folder")


FORCE = typer.Option(False, "--force", help="replace a map.db already in --out")
CAMERA = typer.Option("easy", "--camera", help="simulated camera: easy, hard (rooms of a type alike, people, "
                      "exposure drift, blur) or blind (one fixed image); docs/vision.md")


def _check_camera(camera: str) -> None:
    from topomem.sim.sensors import CAMERA_MODES

    if camera not in CAMERA_MODES:
        _fail(f"--camera must be one of {', '.join(CAMERA_MODES)}, got {camera!r}")


SENSORS_OPT = typer.Option(None, "--sensors", help="camera or camera+laser: what reaches the memory "
                           "(camera: no scan odometry, no laser field, no laser features; default: what the source has)")


@app.command()
def demo(out: str = typer.Option("topomem-demo", help="output folder"),
         seed: int = typer.Option(0, help="seed of the office, sensors and memory"),
         camera: str = CAMERA, force: bool = FORCE) -> None:
    """The built-in office, end to end: map it, score it, write map.db, metrics.json, frames.csv, figures."""
    _check_common(seed, 0.0, "auto")
    _check_camera(camera)
    path = _prepare_out(out, force)
    _print_table(_run_into(path, "sim:office:laps=2", path, MemoryParams(), seed, "cloudy", 0.0, "auto",
                           camera=camera))
    stdout.print(f"wrote {out}/map.db, metrics.json, frames.csv, figures/")


@app.command("map")
def map_cmd(source: str = typer.Argument(..., help="COLD folder, CARMEN log, ROS bag, or sim:office[:laps=N]"),
            out: str = typer.Option(..., help="output folder"),
            config: Optional[Path] = typer.Option(None, help="JSON or YAML file of memory parameters"),
            condition: str = typer.Option("cloudy", help="simulated light: cloudy, sunny or night"),
            odometry_noise: float = typer.Option(0.0, help="simulated wheel-odometry drift level (0 = recorded pose)"),
            features: str = typer.Option("auto", help="auto, camera, laser or both"),
            odom_topic: Optional[str] = ODOM_TOPIC, image_topic: Optional[str] = IMAGE_TOPIC,
            scan_topic: Optional[str] = SCAN_TOPIC, label_topic: Optional[str] = LABEL_TOPIC,
            odom_frame: Optional[str] = ODOM_FRAME, base_frame: Optional[str] = BASE_FRAME,
            truth: Optional[str] = TRUTH, odometry: str = ODOMETRY, rrd: Optional[str] = RRD,
            seed: int = typer.Option(0, help="seed"), camera: str = CAMERA, force: bool = FORCE,
            sensors: Optional[str] = SENSORS_OPT) -> None:
    """One learning pass over SOURCE, then the paper's scoring pass (SPEC 5)."""
    _check_condition(condition)
    _check_odometry(odometry, rrd)
    _check_common(seed, odometry_noise, features, sensors)
    _check_camera(camera)
    params = _load_params(config)
    topics = dict(odom_topic=odom_topic, image_topic=image_topic, scan_topic=scan_topic, label_topic=label_topic,
                  odom_frame=odom_frame, base_frame=base_frame, truth=truth)
    path = _prepare_out(out, force)
    _print_table(_run_into(path, source, path, params, seed, condition, odometry_noise, features, topics=topics,
                           camera=camera, sensors=sensors, odometry=odometry, rrd=rrd))


@app.command("eval")
def eval_cmd(source: str = typer.Argument(..., help="the run to localize"),
             map_file: Path = typer.Option(..., "--map", help="a map.db written by `topomem map`"),
             out: str = typer.Option(..., help="output folder"),
             condition: str = typer.Option("cloudy", help="simulated light"),
             odometry_noise: float = typer.Option(0.0, help="simulated odometry drift level"),
             features: str = typer.Option("auto", help="auto, camera, laser or both"),
             start: str = typer.Option("known", help="known: the run starts at its true pose; unknown: its odometry "
                                       "is moved by a seeded random rigid transform and only the images can place it"),
             odom_topic: Optional[str] = ODOM_TOPIC, image_topic: Optional[str] = IMAGE_TOPIC,
             scan_topic: Optional[str] = SCAN_TOPIC, label_topic: Optional[str] = LABEL_TOPIC,
             odom_frame: Optional[str] = ODOM_FRAME, base_frame: Optional[str] = BASE_FRAME,
             truth: Optional[str] = TRUTH, odometry: str = ODOMETRY, rrd: Optional[str] = RRD,
             seed: int = typer.Option(1, help="seed of this run's sensor noise and of the unknown start"),
             camera: str = CAMERA, sensors: Optional[str] = SENSORS_OPT) -> None:
    """Localize another run against a saved map, without learning."""
    _check_condition(condition)
    _check_odometry(odometry, rrd)
    _check_common(seed, odometry_noise, features, sensors)
    _check_camera(camera)
    if start not in ("known", "unknown"):
        _fail(f"unknown --start {start!r}: use known or unknown")
    topics = dict(odom_topic=odom_topic, image_topic=image_topic, scan_topic=scan_topic, label_topic=label_topic,
                  odom_frame=odom_frame, base_frame=base_frame, truth=truth)
    mem = _load_map(map_file)
    path = _prepare_out(out, writes_map=False)
    _print_table(_run_into(path, source, path, mem.params, seed, condition, odometry_noise, features, mem=mem,
                           topics=topics, start=start, camera=camera, sensors=sensors, odometry=odometry, rrd=rrd))


@app.command()
def info(map_file: Path = typer.Argument(..., metavar="MAP", help="a map.db"),
         params: bool = typer.Option(False, "--params", help="also print every parameter (JSON)")) -> None:
    """What a map file holds, in a few lines (--params adds the parameters)."""
    mem = _load_map(map_file, allow_empty=True)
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


@app.command()
def export(map_file: Path = typer.Argument(..., metavar="MAP", help="a map.db, or the run folder holding it"),
           fmt: str = typer.Option(..., "--format", metavar="tum|kitti|graphml|map_server",
                                   help="tum / kitti: the run's estimated trajectory and the true one where known "
                                   "(for evo); graphml: both layers; map_server: the laser hit grid as YAML + PGM"),
           out: str = typer.Option(..., metavar="PATH", help="a folder (tum, kitti, map_server) or a .graphml file")) -> None:
    """Write a map or its run in the field's formats (docs/ros.md)."""
    from topomem.io.export import FORMATS, export as do_export
    from topomem.io.store import MapFileError

    if fmt not in FORMATS:
        _fail(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if not out.strip():
        _fail("--out is empty: give a path")
    try:
        files = do_export(map_file, fmt, out)
    except (FileNotFoundError, ValueError, MapFileError) as e:
        _fail(str(e))
    except OSError as e:
        _fail(f"cannot write {e.filename or out}: {e.strerror or e}")
    stdout.print("wrote " + ", ".join(str(f) for f in files))


@app.command()
def plot(map_file: Path = typer.Argument(..., help="a map.db"),
         out: str = typer.Option(".", help="output folder")) -> None:
    """Draw a saved map: EPMN places and SMN regions."""
    from topomem.eval.plots import figure_run

    mem = _load_map(map_file)
    if not out.strip():
        _fail("--out is empty: give an output folder")
    g = mem.to_networkx()
    path = np.array([[d["x"], d["y"]] for _, d in g.nodes(data=True)])
    try:
        files = figure_run(mem, path, None, None, None, Path(out), title=str(map_file))
    except OSError as e:
        _fail(f"cannot write to --out {out}: {e.strerror or e}")
    stdout.print("wrote " + ", ".join(str(f) for f in files))


def _navigation_start(mem: Memory, text: Optional[str]):
    """--from: X,Y (the place nearest it) or node:N; without it, the place the memory last
    recognized, or the place nearest its last known pose when that place is gone."""
    from topomem.nav import parse_goal

    if text is None:
        last = mem.last_place()
        if last is not None:
            return last
        pose = mem.odometry.pose_[:2] if mem.last_odometry_ is not None else mem.last_position_
        if pose is None:
            _fail("this map records no last pose: give --from X,Y")
        return (float(pose[0]), float(pose[1]))
    try:
        start = parse_goal(text)
    except ValueError as e:
        _fail(f"bad --from {text!r}: {e}")
    if start["kind"] == "label":
        _fail(f"bad --from {text!r}: give a position X,Y in metres or node:N")
    return start["place"] if start["kind"] == "place" else tuple(start["position"])


@app.command()
def navigate(map_file: Path = typer.Argument(..., help="a map.db"),
             to: str = typer.Option(..., "--to", help="goal: a LABEL (label:NAME if it looks like the others), "
                                    "X,Y in metres (the place nearest it) or node:N (a place id)"),
             from_: Optional[str] = typer.Option(None, "--from", help="start: X,Y (the place nearest it) or node:N; "
                                                 "default: the place the map last recognized"),
             as_json: bool = typer.Option(False, "--json", help="print the plan as JSON on stdout"),
             out: Optional[str] = typer.Option(None, help="folder for route.png, the plan over the map"),
             undriven_penalty: float = typer.Option(1.5, help="cost per metre of a GWR edge the robot never drove, "
                                                    "relative to a driven metre (>= 1; inf leaves them out)"),
             by: str = typer.Option("region", help="the places of a label: region (their SMN region's label) "
                                    "or place (their own)"),
             max_offset: float = typer.Option(2.0, "--max-offset", help="metres a --from or --to position may lie "
                                              "from the nearest place of the map (beyond: no route)")) -> None:
    """Plan a route on a saved map to a label, a position or a place. Exit 1 when there is no route."""
    from topomem.nav import plan as make_plan

    if out is not None and not out.strip():
        _fail("--out is empty: give an output folder")
    try:
        from topomem.nav import parse_goal

        goal = parse_goal(to)
    except ValueError as e:
        _fail(f"bad --to {to!r}: {e}")
    if by not in ("region", "place"):
        _fail(f"--by must be region or place, got {by!r}")
    if math.isnan(undriven_penalty) or undriven_penalty < 1.0:
        _fail(f"--undriven-penalty must be a number >= 1 (inf leaves undriven edges out), got {undriven_penalty}")
    if math.isnan(max_offset) or max_offset < 0:
        _fail(f"--max-offset must be a distance >= 0 in metres, got {max_offset}")
    mem = _load_map(map_file)
    start = _navigation_start(mem, from_)
    try:
        result = make_plan(mem, goal, start=start, undriven_penalty=undriven_penalty, by=by, max_offset_m=max_offset)
    except ValueError as e:
        _fail(str(e))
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
            _fail(f"cannot write to --out {out}: {e.strerror or e}")
        if not as_json:
            stdout.print(f"wrote {Path(out) / 'route.png'}")
    if not result.ok:
        if not as_json:
            console.print(f"[red]no route:[/red] {result.reason}", soft_wrap=True, highlight=False)
        raise typer.Exit(code=1)


# ----------------------------------------------------------------- navigate-bench (issue 10)
MAX_TASKS = 10_000


@app.command("navigate-bench")
def navigate_bench_cmd(world: str = typer.Argument(..., help="sim:office[:seed=K] or a COLD folder with map/ and align.json"),
                       tasks: int = typer.Option(..., "--tasks", help="number of seeded (start, goal label) tasks"),
                       seed: int = typer.Option(0, help="seed of the tasks and of the sensors' noise"),
                       odometry_noise: float = typer.Option(0.0, help="wheel-odometry drift level while driving (0..100)"),
                       behaviours: Optional[Path] = typer.Option(None, help="JSON or YAML table: region label -> behaviour"),
                       radius: float = typer.Option(0.1, help="the robot's radius, m: closer to a wall is a collision"),
                       as_json: bool = typer.Option(False, "--json", help="print the result as JSON on stdout"),
                       out: Optional[str] = typer.Option(None, help="folder for routes.png (planned and driven routes)"),
                       camera: str = CAMERA, sensors: Optional[str] = SENSORS_OPT) -> None:
    """Learn WORLD from its exploration run, then drive N seeded tasks closed loop: success_rate,
    length_ratio, collisions, replans, ms_per_step."""
    from topomem.nav.behaviours import BehaviourTable
    from topomem.nav.bench import learn_world, navigate_bench

    if not 1 <= tasks <= MAX_TASKS:
        _fail(f"--tasks must be 1..{MAX_TASKS}, got {tasks}")
    _check_common(seed, odometry_noise, "auto", sensors)
    _check_camera(camera)
    if not (math.isfinite(radius) and 0.0 < radius <= 1.0):
        _fail(f"--radius must be a number of metres in (0, 1], got {radius}")
    if out is not None and not out.strip():
        _fail("--out is empty: give an output folder")
    table = None
    if behaviours is not None:
        try:
            table = BehaviourTable.load(behaviours)
        except (FileNotFoundError, ValueError) as e:
            _fail(str(e))
    try:
        with Progress(console=console, transient=True) as bar:
            t = bar.add_task(f"learning {world}", total=None)
            learned = learn_world(world, camera=camera, sensors=sensors)
            bar.update(t, visible=False)
            t = bar.add_task(f"driving {tasks} tasks", total=tasks)
            result, outcomes, learned = navigate_bench(world, tasks, seed=seed, odometry_noise=odometry_noise,
                                                       radius_m=radius, behaviours=table, world=learned,
                                                       progress=lambda k: bar.advance(t, k), sensors=sensors)
    except (FileNotFoundError, ValueError) as e:
        _fail(str(e))
    if out is not None:
        from topomem.nav.figures import figure_navigation

        try:
            Path(out).mkdir(parents=True, exist_ok=True)
            figure_navigation(learned, outcomes, Path(out) / "routes.png", table,
                              title=f"{learned.name}: {tasks} tasks, odometry noise {odometry_noise:g}")
        except OSError as e:
            _fail(f"cannot write to --out {out}: {e.strerror or e}")
    if as_json:
        stdout.print_json(json.dumps(result))
        return
    lr = result["length_ratio"]
    stdout.print(f"{result['world']}: {result['tasks']} tasks, odometry noise {odometry_noise:g}: "
                 f"success {100 * result['success_rate']:.1f} %, length ratio "
                 f"{'n/a' if lr is None else f'{lr:.3f}'}, {result['collisions']} collisions, "
                 f"{result['replans']} replans, {result['ms_per_step']:.2f} ms per step (controller)")
    for f in result["failures"]:
        stdout.print(f"  task {f['task']} (goal {f['goal']}): {f['reason']}")

# ------------------------------------------------------------------ lifelong (issue 11)
@app.command()
def lifelong(ctx: typer.Context,
             world: str = typer.Argument(..., help="sim:office[:seed=N], or a COLD folder (its map along its trajectory)"),
             laps: int = typer.Option(..., help="laps to tour"),
             conditions: str = typer.Option("cloudy,sunny,night", help="the light, one a lap, cycling (comma-separated)"),
             odometry_noise: float = typer.Option(0.0, help="wheel-odometry drift level (0: the recorded pose)"),
             change_at: Optional[int] = typer.Option(None, help="after this lap a doorway closes and a new room opens"),
             seed: int = typer.Option(0, help="seed of the sensors, the odometry and the memory"),
             out: str = typer.Option(..., help="output folder: laps.csv, frames.csv, map.db, lifelong.json, figures/"),
             features: str = typer.Option("camera", help="camera (rendered images, random CNN) or cheap (a stand-in)"),
             resume: bool = typer.Option(False, "--resume", help="continue the run saved in --out from its last lap"),
             as_json: bool = typer.Option(False, "--json", help='print {"laps": [...], "change": {...}} on stdout'),
             camera: str = CAMERA, force: bool = FORCE, sensors: Optional[str] = SENSORS_OPT) -> None:
    """Tour WORLD lap after lap, learning all the while, and score every lap (docs/lifelong.md)."""
    from contextlib import ExitStack

    from topomem.io.folderlock import FolderLocked, folder_lock
    from topomem.eval.lifelong import Lifelong, figure_laps

    conds = tuple(c.strip() for c in conditions.split(",") if c.strip())
    for c in conds:
        _check_condition(c)
    _check_common(seed, odometry_noise, "auto", sensors)
    _check_camera(camera)
    if not out.strip():
        _fail("--out is empty: give an output folder")
    held = ExitStack()

    def lock() -> None:
        try:
            Path(out).mkdir(parents=True, exist_ok=True)
            held.enter_context(folder_lock(out))
        except FolderLocked as e:
            _fail(str(e))
        except OSError as e:
            _fail(f"cannot write to --out {out}: {e.strerror or e}")

    with held:
        if resume:
            if not ((Path(out) / "lifelong.json").is_file() or (Path(out) / "map.db").is_file()):
                _fail(f"--resume: {out} holds no lifelong.json to continue")
            lock()
            try:
                run = Lifelong.load(out)
            except (FileNotFoundError, ValueError) as e:
                _fail(str(e))
            from topomem.io.sensing import check_sensors

            given = dict(world=world, seed=seed, conditions=list(conds), odometry_noise=float(odometry_noise),
                         change_at=change_at, features=features, camera=camera,
                         sensors=check_sensors(sensors) or "camera+laser")
            _check_resumed(run.params_dict(), given, _given_options(ctx))
            try:
                run.extend(laps)
            except ValueError as e:
                _fail(str(e))
            path = _prepare_out(out, force=True)
        else:
            try:
                run = Lifelong(world, laps, conds, odometry_noise, change_at, seed, features, camera=camera,
                               sensors=sensors)
            except (FileNotFoundError, ValueError) as e:
                _fail(str(e))
            lock()
            path = _prepare_out(out, force)
            for name in ("laps.csv", "frames.csv", "lifelong.json"):
                (path / name).unlink(missing_ok=True)
        _lifelong_laps(run, path, out, world, as_json, figure_laps)


def _given_options(ctx) -> set[str]:
    """The options the user gave on the command line (not left at their defaults)."""
    # (compared by name: typer may carry its own copy of click's ParameterSource)
    return {name for name in ctx.params
            if getattr(ctx.get_parameter_source(name), "name", "DEFAULT") not in ("DEFAULT", "DEFAULT_MAP")}


def _check_resumed(saved: dict, given: dict, explicit: set[str]) -> None:
    """--resume continues the saved run as it was: WORLD, and every run option given, must be the saved one."""
    flags = {"world": "WORLD", "seed": "--seed", "conditions": "--conditions", "odometry_noise": "--odometry-noise",
             "change_at": "--change-at", "features": "--features", "camera": "--camera", "sensors": "--sensors"}
    for key, flag in flags.items():
        if key != "world" and key not in explicit:
            continue
        if given[key] != saved[key]:
            shown = ",".join(saved[key]) if key == "conditions" else saved[key]
            _fail(f"--resume: {flag} differs from the saved run's ({shown}); resume with the saved run's "
                  f"options, or start a new run in another folder")


def _lifelong_laps(run, path: Path, out: str, world: str, as_json: bool, figure_laps) -> None:
    import sqlite3

    from topomem.io.folderlock import FolderLocked

    def show(row: dict) -> None:
        lab = "n/a" if row["label_accuracy"] is None else f"{100 * row['label_accuracy']:.1f} %"
        console.print(f"lap {row['lap']} ({row['condition']}): {row['episodic_nodes']} places, {row['semantic_nodes']} "
                      f"regions, {100 * row['accuracy_0.1m']:.1f} % within 0.1 m, labels {lab}, "
                      f"{row['ms_per_frame_median']:.2f} ms/frame median", highlight=False)

    try:
        result = run.run(path, on_lap=show)
        (path / "result.json").write_text(json.dumps(result, indent=1))
        figure_laps(result["laps"], path / "figures" / "lifelong.png", title=f"{world}: {run.lap_} laps")
    except FolderLocked as e:
        _fail(str(e))
    except OSError as e:
        _fail(f"cannot write {e.filename or out}: {e.strerror or e} (the last lap saved is kept: --resume continues)")
    except sqlite3.Error as e:
        _fail(f"cannot write {path / 'map.db'}: {e} (the last lap saved is kept: --resume continues)")
    except ValueError as e:
        _fail(str(e))
    _finish_out(path)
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


# ------------------------------------------------------------------ bench (issue 26)
@app.command()
def bench(worlds: list[str] = typer.Argument(..., help="worlds: sim:office:seed=N, sim:building:seed=N, or seed "
                                             "ranges such as sim:building:seed=1000-1019"),
          camera: Optional[str] = typer.Option(None, "--camera", help="simulated camera: easy, hard or blind "
                                               "(default: the source's)"),
          sensors: Optional[str] = SENSORS_OPT,
          odometry_noise: float = typer.Option(1.0, help="wheel-odometry drift level of the localization runs and "
                                               "the navigation tasks"),
          tasks: int = typer.Option(10, "--tasks", help="navigation tasks per world (0: none)"),
          starts: int = typer.Option(10, "--starts", help="unknown starts per world"),
          jobs: int = typer.Option(1, "--jobs", help="worlds run at once (joblib processes)"),
          scheduler: Optional[str] = typer.Option(None, "--scheduler", help="address of a Dask scheduler "
                                                  "(tcp://host:port): the worlds run on its cluster"),
          blind_row: bool = typer.Option(False, "--blind-row", help="run every world again with the blind camera "
                                         "(the control row)"),
          max_frames: Optional[int] = typer.Option(None, help="score only the first N frames of each run (small benches)"),
          nav_steps: Optional[int] = typer.Option(None, help="step budget of a navigation task (default 1200)"),
          as_json: bool = typer.Option(False, "--json", help="print rows and summary as JSON on stdout"),
          out: Optional[str] = typer.Option(None, help="folder for worlds.csv and bench.json")) -> None:
    """Per world: the paper protocol, localization (same run, unknown starts, a second run) and
    navigation; one row a world and a summary (docs/vision.md)."""
    from topomem.eval.bench import BenchConfig, run_bench, write_outputs

    _check_common(0, odometry_noise, "auto", sensors)
    if camera is not None and camera not in ("easy", "hard", "blind"):
        _fail(f"--camera must be one of easy, hard, blind, got {camera!r}")
    if not 1 <= jobs <= 256:
        _fail(f"--jobs must be 1..256, got {jobs}")
    if out is not None and not out.strip():
        _fail("--out is empty: give an output folder")
    cfg = BenchConfig(camera=camera, sensors=sensors, odometry_noise=odometry_noise, tasks=tasks, starts=starts,
                      max_frames=max_frames, nav_steps=nav_steps)
    try:
        cfg.validate()
        from topomem.eval.bench import expand_worlds

        n = len(expand_worlds(worlds)) * (2 if blind_row else 1)
        with Progress(console=console, transient=True) as bar:
            t = bar.add_task(f"bench: {n} worlds", total=n)
            result = run_bench(worlds, cfg, jobs=jobs, scheduler=scheduler, blind_row=blind_row,
                               progress=lambda k: bar.advance(t, k))
    except (FileNotFoundError, ValueError) as e:
        _fail(str(e))
    if out is not None:
        try:
            write_outputs(result, out)
        except OSError as e:
            _fail(f"cannot write to --out {out}: {e.strerror or e}")
    if as_json:
        stdout.print_json(json.dumps(result))
        return
    _print_bench(result)
    if out is not None:
        stdout.print(f"wrote {out}/worlds.csv, {out}/bench.json")


def _print_bench(result: dict) -> None:
    def pct(v):
        return "n/a" if v is None else f"{100 * v:.1f}"

    t = Table(title="topomem bench (percent; false = reported localized while > 0.5 m off)")
    for c in ("world", "camera", "EPMN 0.1m", "SMN", "track 0.25m", "reloc<=30", "reloc false", "run2 0.5m",
              "run2 false", "nav ok", "length", "coll."):
        t.add_column(c, justify="left" if c in ("world", "camera") else "right")
    for r in result["rows"]:
        lr = r["nav_length_ratio"]
        t.add_row(r["world"], r["camera"], pct(r["epmn_accuracy_0.1m"]), pct(r["smn_label_accuracy"]),
                  pct(r["track_accuracy_0.25m"]), pct(r["reloc_within_30"]), pct(r["reloc_false_localized"]),
                  pct(r["run2_accuracy_0.5m_on_map"]), pct(r["run2_false_localized"]), pct(r["nav_success"]),
                  "n/a" if lr is None else f"{lr:.2f}", "n/a" if r["nav_collisions"] is None else str(r["nav_collisions"]))
    for cam, s in result["summary"].items():
        m = s["mean"]
        lr = m["nav_length_ratio"]
        t.add_row(f"mean of {s['worlds']}", cam, pct(m["epmn_accuracy_0.1m"]), pct(m["smn_label_accuracy"]),
                  pct(m["track_accuracy_0.25m"]), pct(m["reloc_within_30"]), pct(m["reloc_false_localized"]),
                  pct(m["run2_accuracy_0.5m_on_map"]), pct(m["run2_false_localized"]), pct(m["nav_success"]),
                  "n/a" if lr is None else f"{lr:.2f}",
                  "n/a" if m["nav_collisions"] is None else f"{m['nav_collisions']:.1f}")
    stdout.print(t)
    for cam, s in result["summary"].items():
        w = s["worst"]
        parts = [f"{k} {w[k]['world']} ({w[k]['value']:.3f})" for k in ("reloc_within_30", "nav_success",
                                                                         "epmn_accuracy_0.1m") if k in w]
        stdout.print(f"worst world ({cam}): " + "; ".join(parts))


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
