"""The `topomem` command line: demo, map, eval, info, plot."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from . import __version__
from .memory import Memory
from .params import MemoryParams

app = typer.Typer(add_completion=False, help="topomem: a lifelong topological memory for mobile robots.",
                  no_args_is_help=True)
console = Console(stderr=True, emoji=False)
stdout = Console(emoji=False, soft_wrap=True)


def _fail(msg: str) -> None:
    console.print(f"[red]error:[/red] {msg}", soft_wrap=True, markup=True, highlight=False)
    raise typer.Exit(code=2)


def _load_params(config: Optional[Path]) -> MemoryParams:
    if config is None:
        return MemoryParams()
    if not config.is_file():
        _fail(f"config file not found: {config}")
    try:
        data = json.loads(config.read_text()) if config.suffix == ".json" else __import__("yaml").safe_load(config.read_text())
        params = MemoryParams.from_dict(data.get("params", data) if isinstance(data, dict) else {})
        params.validate()
    except (ValueError, TypeError) as e:
        _fail(f"bad config {config}: {e}")
    return params


def _run(source_spec: str, out: Path, params: MemoryParams, seed: int, condition: str, odometry_noise: float,
         features: str, mem: Memory | None = None, topics: dict | None = None) -> dict:
    from .datasets import open_source
    from .metrics import Featurizer, inference_pass, learn_pass, memory_timing, node_truth, timing
    from .plots import figure_run

    try:
        source = open_source(source_spec, condition=condition, odometry_noise=odometry_noise, seed=seed, topics=topics)
    except (FileNotFoundError, ValueError, ImportError) as e:
        _fail(str(e))
    learning = mem is None
    mem = mem or Memory(params, seed=seed)
    featurizer = Featurizer(features, seed=seed)
    use_odo = odometry_noise > 0
    out.mkdir(parents=True, exist_ok=True)
    learned = None
    try:
        with Progress(console=console, transient=True) as bar:
            if learning:
                task = bar.add_task(f"learning {source.name}", total=source.n_frames)
                learned = learn_pass(mem, source, featurizer, use_odo, progress=lambda k: bar.advance(task, k))
            task = bar.add_task(f"scoring {source.name}", total=source.n_frames)
            truth = node_truth(learned) if (learned and use_odo) else None
            metrics, rows = inference_pass(mem, source, learned, featurizer, use_odo,
                                           truth, progress=lambda k: bar.advance(task, k))
    except ValueError as e:
        _fail(str(e))
    result = {
        "source": source.name,
        "kind": source.kind,
        "frames": metrics["frames"],
        "epmn": metrics["epmn"],
        "smn": metrics["smn"],
        # learning: sensors, features and both layers; eval: sensors, features and localization
        "timing": {**timing(learned.ms_per_frame), **memory_timing(learned)} if learned else metrics["timing"],
        "condition": condition,
        "odometry_noise": odometry_noise,
        "scored_against": "ground truth node positions" if use_odo else "input positions",
        "reference_topomap_nodes": source.info.get("reference_nodes"),
        "params": mem.params.to_dict(),
        "seed": seed,
        "version": __version__,
    }
    if learning:
        mem.save(out / "map.db")
    (out / "metrics.json").write_text(json.dumps(result, indent=2))
    with open(out / "frames.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)
    path = np.array([[r["true_x"], r["true_y"]] for r in rows])
    if learned and learned.snapshots:
        from .plots import figure_camera_strip

        (out / "figures").mkdir(parents=True, exist_ok=True)
        figure_camera_strip([s[1] for s in learned.snapshots], out / "figures" / "camera_strip.png",
                            [f"frame {s[0]}: {s[2]}" for s in learned.snapshots])
    figure_run(mem, path, source.world, learned.nodes_over_time if learned else [],
               learned.tqe_over_time if learned else [], out / "figures", title=source.name,
               to_world=source.to_world)
    return result


def _check_condition(condition: str) -> None:
    if condition not in ("cloudy", "sunny", "night"):
        _fail(f"unknown condition {condition!r}: use cloudy, sunny or night")


def _load_map(map_file: Path, allow_empty: bool = False) -> Memory:
    from .store import MapFileError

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
              f"{100 * e['accuracy_0.1m']:.1f} % within 0.1 m")
    acc = "n/a (no labels)" if s["label_accuracy"] is None else f"{100 * s['label_accuracy']:.1f} % labels"
    t.add_row("SMN regions", str(s["nodes"]), str(s["edges"]), f"{s['tqe']:.4f}", acc)
    stdout.print(t)
    if e.get("accuracy_0.1m_on_map") is not None and e["on_map_share"] < 1.0:
        stdout.print(f"on the map (a place within 0.5 m): {100 * e['on_map_share']:.1f} % of frames, "
                                   f"{100 * e['accuracy_0.1m_on_map']:.1f} % of those within 0.1 m")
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


@app.command()
def demo(out: Path = typer.Option(Path("topomem-demo"), help="output folder"),
         seed: int = typer.Option(0, help="seed of the office, sensors and memory")) -> None:
    """The built-in office, end to end: map it, score it, write map.db, metrics.json, frames.csv, figures."""
    _print_table(_run("sim:office:laps=2", out, MemoryParams(), seed, "cloudy", 0.0, "auto"))
    stdout.print(f"wrote {out}/map.db, metrics.json, frames.csv, figures/")


@app.command("map")
def map_cmd(source: str = typer.Argument(..., help="COLD folder, CARMEN log, ROS bag, or sim:office[:laps=N]"),
            out: Path = typer.Option(..., help="output folder"),
            config: Optional[Path] = typer.Option(None, help="JSON or YAML file of memory parameters"),
            condition: str = typer.Option("cloudy", help="simulated light: cloudy, sunny or night"),
            odometry_noise: float = typer.Option(0.0, help="simulated wheel-odometry drift level (0 = recorded pose)"),
            features: str = typer.Option("auto", help="auto, camera, laser or both"),
            odom_topic: Optional[str] = ODOM_TOPIC, image_topic: Optional[str] = IMAGE_TOPIC,
            scan_topic: Optional[str] = SCAN_TOPIC, label_topic: Optional[str] = LABEL_TOPIC,
            seed: int = typer.Option(0, help="seed")) -> None:
    """One learning pass over SOURCE, then the paper's scoring pass (SPEC 5)."""
    _check_condition(condition)
    topics = dict(odom_topic=odom_topic, image_topic=image_topic, scan_topic=scan_topic, label_topic=label_topic)
    _print_table(_run(source, out, _load_params(config), seed, condition, odometry_noise, features, topics=topics))


@app.command("eval")
def eval_cmd(source: str = typer.Argument(..., help="the run to localize"),
             map_file: Path = typer.Option(..., "--map", help="a map.db written by `topomem map`"),
             out: Path = typer.Option(..., help="output folder"),
             condition: str = typer.Option("cloudy", help="simulated light"),
             odometry_noise: float = typer.Option(0.0, help="simulated odometry drift level"),
             features: str = typer.Option("auto", help="auto, camera, laser or both"),
             odom_topic: Optional[str] = ODOM_TOPIC, image_topic: Optional[str] = IMAGE_TOPIC,
             scan_topic: Optional[str] = SCAN_TOPIC, label_topic: Optional[str] = LABEL_TOPIC,
             seed: int = typer.Option(1, help="seed of this run's sensor noise")) -> None:
    """Localize another run against a saved map, without learning."""
    _check_condition(condition)
    topics = dict(odom_topic=odom_topic, image_topic=image_topic, scan_topic=scan_topic, label_topic=label_topic)
    mem = _load_map(map_file)
    _print_table(_run(source, out, mem.params, seed, condition, odometry_noise, features, mem=mem, topics=topics))


@app.command()
def info(map_file: Path = typer.Argument(..., help="a map.db")) -> None:
    """What a map file holds."""
    mem = _load_map(map_file, allow_empty=True)
    c = stdout
    c.print(f"map {map_file}: {mem.n_frames_} frames learned, seed {mem.seed}, labels {mem.label_names()}")
    if mem.episodic is not None:
        c.print(f"EPMN: {mem.episodic.n_nodes} places, {mem.episodic.n_edges} edges, "
                f"{len(mem.episodic.links_)} driven links, {mem.episodic.n_features} features")
        c.print(f"SMN: {mem.semantic.n_nodes} regions, {mem.semantic.n_edges} edges")
    c.print_json(json.dumps(mem.params.to_dict()))


@app.command()
def plot(map_file: Path = typer.Argument(..., help="a map.db"),
         out: Path = typer.Option(Path("."), help="output folder")) -> None:
    """Draw a saved map: EPMN places and SMN regions."""
    from .plots import figure_run

    mem = _load_map(map_file)
    g = mem.to_networkx()
    path = np.array([[d["x"], d["y"]] for _, d in g.nodes(data=True)])
    files = figure_run(mem, path, None, [], [], out, title=str(map_file))
    stdout.print("wrote " + ", ".join(str(f) for f in files))


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
