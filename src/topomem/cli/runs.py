"""A learning or scoring run over a source (map, eval, demo): the passes, metrics.json, frames.csv,
trajectory.tum, the figures, and the table printed after it."""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path

import numpy as np
from rich.progress import Progress
from rich.table import Table

from topomem import __version__
from topomem.cli.common import console, fail, finish_out, open_recorder, stdout, undo_untouched
from topomem.memory import Memory
from topomem.params import MemoryParams

log = logging.getLogger("topomem")


@dataclasses.dataclass
class RunSpec:
    """How a run is made (the options of map and eval)."""

    seed: int = 0
    condition: str = "cloudy"
    odometry_noise: float = 0.0
    features: str = "auto"
    topics: dict | None = None  # bag topics and frames, --truth (None values: not given)
    start: str = "known"
    camera: str = "easy"
    sensors: str | None = None
    odometry: str = "recorded"
    rrd: str | None = None
    view: bool = False


def run_into(out: Path, source_spec: str, params: MemoryParams, spec: RunSpec, mem: Memory | None = None) -> dict:
    """`run`, with file-system errors as one-line errors; the folder stays INCOMPLETE on failure."""
    import sqlite3

    try:
        try:
            result = run(source_spec, out, params, spec, mem)
        except OSError as e:
            fail(f"cannot write {e.filename or out}: {e.strerror or e} (a map.db already there is kept)")
        except sqlite3.Error as e:  # (a full disk while the map is written: the old map.db stays)
            fail(f"cannot write {out / 'map.db'}: {e} (a map.db already there is kept)")
    except BaseException:
        undo_untouched(out)
        raise
    finish_out(out)
    return result


def run(source_spec: str, out: Path, params: MemoryParams, spec: RunSpec, mem: Memory | None = None) -> dict:
    """Learn (mem None) and score, or localize against `mem`; writes out/ and returns metrics.json's content."""
    seed, condition, odometry_noise, features = spec.seed, spec.condition, spec.odometry_noise, spec.features
    start, camera, sensors, odometry, rrd = spec.start, spec.camera, spec.sensors, spec.odometry, spec.rrd
    from topomem.io.datasets import open_source
    from topomem.eval.metrics import (CsvStream, Featurizer, inference_pass, learn_pass, map_ate, memory_timing, node_truth,
                          read_columns, timing)
    from topomem.eval.plots import figure_localization, figure_run

    topics = {k: v for k, v in (spec.topics or {}).items() if v is not None}
    world_note = None
    if mem is not None and source_spec.startswith("sim:"):
        source_spec, world_note = map_world(source_spec, mem)
        if world_note:
            log.warning(world_note)
    if mem is not None:  # a bag's scans are resampled to the map's field of view
        topics["laser_fov_deg"] = mem.params.localizer.laser_fov_deg
    try:
        source = open_source(source_spec, condition=condition, odometry_noise=odometry_noise, seed=seed, topics=topics,
                             camera=camera)
    except (FileNotFoundError, ValueError, ImportError) as e:
        fail(str(e))
    bag_only = sorted(k for k in ("truth", "odom_frame", "base_frame") if k in topics)
    if source.kind != "rosbag" and bag_only:
        fail(f"--{bag_only[0].replace('_', '-')} applies to ROS bags; {source.name} is a {source.kind} source")
    from topomem.io.sensing import with_sensors

    # --sensors camera: the frames lose their scans before anything reads them
    source, sensor_use = with_sensors(source, sensors)
    learning = mem is None
    recorder = open_recorder(rrd, spec.view, source.name)
    if recorder is not None:  # the current camera frame, as the frames are read
        source = recorder.frames(source)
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
        mem.world_ = world_of(source_spec, source.kind, seed)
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
                                     growth=lambda i, e, s: (growth.write((i, e, s)),
                                                             recorder is not None and recorder.learning(i, mem)),
                                     trusted_odometry=trusted)
                growth.close()
            task = bar.add_task(f"scoring {source.name}", total=source.n_frames)
            truth = node_truth(learned) if (learned and use_odo) else None
            metrics, _ = inference_pass(mem, source, learned, featurizer, use_odo, truth,
                                        progress=lambda k: bar.advance(task, k), start=start, seed=seed,
                                        rows_csv=out / "frames.csv", trusted_odometry=trusted,
                                        on_row=None if recorder is None else (lambda row: recorder.frame(row, mem)))
    except ValueError as e:
        fail(str(e))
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
        "ground_truth": truth_of(source),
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
        without_truth(result, mem)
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
    path_is = "true path (ground truth)" if has_truth else "path: the input odometry (no ground truth)"
    figure_run(mem, path, source.world, learned.nodes_over_time if learned else None,
               learned.tqe_over_time if learned else None, out / "figures", title=source.name,
               to_world=source.to_world, path_is=path_is)
    if use_odo:
        figure_localization(mem, cols, source.world, out / "figures" / "localization.png",
                            title=f"{source.name}: odometry noise {odometry_noise}, start {start}",
                            to_world=source.to_world)
    return result


def world_of(spec: str, kind: str, seed: int) -> dict:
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


def map_world(spec: str, mem: Memory) -> tuple[str, str | None]:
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


def truth_of(source) -> str | None:
    """Where the scores' ground truth comes from (None: the source has none)."""
    if source.kind == "rosbag":
        return source.info.get("ground_truth")
    return {"sim": "the simulator's true pose", "carmen": "the log's corrected poses (FLASER)"}.get(
        source.kind, "the dataset's poses")


_NEED_TRUTH = ("position_error_m", "accuracy_0.1m_on_map", "on_map_share", "place_within_0.1m_share", "map_ate_m")
_LOC_NEED_TRUTH = ("accuracy_0.25m", "accuracy_0.5m", "median_error_m", "odometry_median_error_m",
                   "relocalized_after_frames", "false_localized_share", "accuracy_0.5m_on_map")


def without_truth(result: dict, mem: Memory) -> None:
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


def print_table(result: dict) -> None:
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


