"""bench: per world the paper protocol, localization and navigation; a row a world and a summary (issue 26)."""

from __future__ import annotations

import json
from typing import Optional

import typer
from rich.progress import Progress
from rich.table import Table

from topomem.cli.common import check_common, check_out, console, fail, stdout
from topomem.cli.options import CONFIG, SENSORS, Options, command, json_flag, param


def register(app: typer.Typer) -> None:
    command(app, None,
            param("worlds", list[str], typer.Argument(..., help="worlds: sim:office:seed=N, sim:building:seed=N, or "
                                                      "seed ranges such as sim:building:seed=1000-1019")),
            param("camera", Optional[str], typer.Option(None, "--camera", help="simulated camera: easy, hard or "
                                                        "blind (default: the source's)")),
            SENSORS,
            param("odometry_noise", float, typer.Option(1.0, help="wheel-odometry drift level of the localization "
                                                        "runs and the navigation tasks")),
            param("tasks", int, typer.Option(10, "--tasks", help="navigation tasks per world (0: none)")),
            param("starts", int, typer.Option(10, "--starts", help="unknown starts per world")),
            param("jobs", int, typer.Option(1, "--jobs", help="worlds run at once (joblib processes)")),
            param("scheduler", Optional[str], typer.Option(None, "--scheduler", help="address of a Dask scheduler "
                                                           "(tcp://host:port): the worlds run on its cluster")),
            param("blind_row", bool, typer.Option(False, "--blind-row", help="run every world again with the "
                                                  "blind camera (the control row)")),
            param("max_frames", Optional[int], typer.Option(None, help="score only the first N frames of each run "
                                                            "(small benches)")),
            param("nav_steps", Optional[int], typer.Option(None, help="step budget of a navigation task "
                                                           "(default 1200)")),
            param("features", str, typer.Option("auto", help="auto, camera (the random CNN), hog or gist "
                                                "(docs/features.md)")),
            json_flag("print rows and summary as JSON on stdout"),
            param("out", Optional[str], typer.Option(None, help="folder for worlds.csv and bench.json")),
            CONFIG("JSON or YAML file of command options (docs/cli.md)"))(bench)


def bench(o: Options) -> None:
    """Per world: the paper protocol, localization (same run, unknown starts, a second run) and
    navigation; one row a world and a summary (docs/vision.md)."""
    from topomem.eval.bench import BenchConfig, expand_worlds, run_bench, write_outputs

    check_common(0, o.odometry_noise, o.features, o.sensors)
    if o.camera is not None and o.camera not in ("easy", "hard", "blind"):
        fail(f"--camera must be one of easy, hard, blind, got {o.camera!r}")
    if not 1 <= o.jobs <= 256:
        fail(f"--jobs must be 1..256, got {o.jobs}")
    check_out(o.out)
    cfg = BenchConfig(camera=o.camera, sensors=o.sensors, odometry_noise=o.odometry_noise, tasks=o.tasks,
                      starts=o.starts, max_frames=o.max_frames, nav_steps=o.nav_steps, features=o.features)
    try:
        cfg.validate()
        n = len(expand_worlds(o.worlds)) * (2 if o.blind_row else 1)
        with Progress(console=console, transient=True) as bar:
            t = bar.add_task(f"bench: {n} worlds", total=n)
            result = run_bench(o.worlds, cfg, jobs=o.jobs, scheduler=o.scheduler, blind_row=o.blind_row,
                               progress=lambda k: bar.advance(t, k))
    except (FileNotFoundError, ValueError) as e:
        fail(str(e))
    if o.out is not None:
        try:
            write_outputs(result, o.out)
        except OSError as e:
            fail(f"cannot write to --out {o.out}: {e.strerror or e}")
    if o.as_json:
        stdout.print_json(json.dumps(result))
        return
    print_bench(result)
    if o.out is not None:
        stdout.print(f"wrote {o.out}/worlds.csv, {o.out}/bench.json")


def print_bench(result: dict) -> None:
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
