"""The localization targets, measured: docs/results.md's localization tables.

    python benchmarks/localization.py [--runs freiburg/seq1_cloudy1,...] [--json out.json] [--skip-office]
    python benchmarks/localization.py --markdown out.json   (write its tables into docs/results.md)

Per shared COLD run: a map from the recorded pose (the paper protocol), then the same run
(sensor seed 1) localized against it from drifting odometry (noise 1 and 3, known start), at night
and in sun (noise 1), from 20 seeded unknown starts (noise 1, 100 frames each), and the run mapped
from drifting odometry (noise 1). Cross-run pairs: Freiburg seq2 on seq1's map, Saarbruecken seq1
on seq2's (noise 1, unknown start). The office: 10 laps mapped from odometry noise 1.
Ground truth is used for scoring only.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from topomem import Memory, MemoryParams
from topomem.io.datasets import open_source
from topomem.io.datasets.sources import Source
from topomem.eval.metrics import Featurizer, inference_pass, learn_pass, map_ate, node_truth
from topomem.sim import Odometry

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cold"
RUNS = ["freiburg/seq1_cloudy1", "freiburg/seq2_cloudy1", "freiburg/seq3_cloudy1",
        "saarbruecken/seq1_cloudy1", "saarbruecken/seq2_cloudy1"]
CROSS = [("freiburg/seq2_cloudy1", "freiburg/seq1_cloudy1"), ("saarbruecken/seq1_cloudy1", "saarbruecken/seq2_cloudy1")]


def records(spec: str, condition: str, seed: int, featurizer: Featurizer) -> list:
    """The run's frames with features and without images (sensor noise seeded by `seed`)."""
    src = open_source(spec, condition=condition, seed=seed)
    out = []
    frames = list(src.frames())
    feats = featurizer.batch(frames)
    for fr, fv in zip(frames, feats):
        out.append(dataclasses.replace(fr, image=None, features=fv))  # the laser stays: scan odometry
    return out


def with_odometry(recs: list, level: float, seed: int) -> list:
    """The same frames with odometry of drift `level`, as the sources make it."""
    poses = np.array([r.pose for r in recs])
    odo = Odometry.level(level).run(poses, np.random.Generator(np.random.PCG64([seed, 7])))
    return [dataclasses.replace(r, odometry=odo[i].copy()) for i, r in enumerate(recs)]


def as_source(recs: list, name: str) -> Source:
    return Source(name, "cold", len(recs), lambda: iter(recs))


def localize(mem: Memory, recs: list, start: str = "known", seed: int = 1) -> dict:
    metrics, _ = inference_pass(mem, as_source(recs, "run"), None, Featurizer(), use_odometry=True,
                                start=start, seed=seed)
    loc = metrics["localization"]
    loc["label_accuracy"] = metrics["smn"]["label_accuracy"]
    loc["ms_per_frame_median"] = metrics["timing"]["ms_per_frame_median"]
    return loc


def trials(mem: Memory, recs: list, n: int = 20, frames: int = 100, seed: int = 0) -> dict:
    """n seeded unknown starts at random frames: relocalized within 30 frames in how many."""
    rng = np.random.default_rng(seed)
    after, false = [], []
    for k in range(n):
        first = int(rng.integers(0, max(1, len(recs) - frames)))
        part = [dataclasses.replace(r, index=i) for i, r in enumerate(recs[first:first + frames])]
        metrics, rows = inference_pass(mem, as_source(part, "slice"), None, Featurizer(), use_odometry=True,
                                       start="unknown", seed=1000 + k)
        after.append(metrics["localization"]["relocalized_after_frames"])
        false.append(metrics["localization"]["false_localized_share"])
    # relocalized_after_frames counts the frames before the first of 20 within 0.5 m: <= 30
    ok = [a is not None and a <= 30 for a in after]
    return {"starts": n, "relocalized_within_30": float(np.mean(ok)), "after": after,
            "false_localized_share": float(np.mean(false))}


def run_cold(spec: str, out: dict) -> Memory:
    path = str(DATA / spec)
    fz = Featurizer(seed=0)
    mem = Memory(MemoryParams(), seed=0)
    src = open_source(path, seed=0)
    learned = learn_pass(mem, src, fz, use_odometry=False)
    row = {"places": mem.episodic.n_nodes}
    cloudy = records(path, "cloudy", 1, fz)
    for level in (1, 3):
        row[f"noise{level}"] = localize(mem, with_odometry(cloudy, level, 1))
    for cond in ("night", "sunny"):
        row[cond] = localize(mem, with_odometry(records(path, cond, 1, fz), 1, 1))
    row["unknown_start"] = trials(mem, with_odometry(cloudy, 1, 1))
    # mapping from drifting odometry
    m2 = Memory(MemoryParams(), seed=0)
    src1 = open_source(path, seed=0, odometry_noise=1)
    l2 = learn_pass(m2, src1, fz, use_odometry=True)
    truth = node_truth(l2)
    metrics, _ = inference_pass(m2, src1, l2, fz, use_odometry=True, truth=truth)
    row["mapping_noise1"] = {"places": m2.episodic.n_nodes, "accuracy_0.25m": metrics["epmn"]["accuracy_0.25m"],
                             "map_ate_m": map_ate(m2, truth), "closures": m2.loops.n_closures_,
                             "hit_matches": m2.odometry.n_hit_matches_,
                             "localization": metrics["localization"]}
    out[spec] = row
    print(spec, json.dumps(row), flush=True)
    del learned
    return mem


def run_office(out: dict, laps: int = 10) -> None:
    fz = Featurizer(seed=0)
    mem = Memory(MemoryParams(), seed=0)
    src = open_source(f"sim:office:laps={laps}", seed=0, odometry_noise=1)
    t = time.perf_counter()
    places = []  # places after each frame
    learned = learn_pass(mem, src, fz, use_odometry=True, growth=lambda i, e, s: places.append(e))
    secs = time.perf_counter() - t
    one = open_source("sim:office:laps=1", seed=0).n_frames
    counts = np.array(places)[:, None]
    truth = node_truth(learned)
    metrics, _ = inference_pass(mem, src, learned, fz, use_odometry=True, truth=truth)
    row = {"frames": len(counts), "frames_per_lap": one,
           "places_after_lap": [int(counts[min(len(counts), one * k) - 1, 0]) for k in range(1, laps + 1)],
           "map_ate_m": map_ate(mem, truth), "closures": mem.loops.n_closures_, "hit_matches": mem.odometry.n_hit_matches_,
           "accuracy_0.25m": metrics["epmn"]["accuracy_0.25m"], "localization": metrics["localization"],
           "seconds": secs}
    row["ratio_last_to_lap2"] = row["places_after_lap"][-1] / row["places_after_lap"][1]
    out[f"sim:office:laps={laps}"] = row
    print("office", json.dumps(row), flush=True)


LOC_BEGIN, LOC_END = "<!-- localization:begin -->", "<!-- localization:end -->"


def pct(v) -> str:
    return "n/a" if v is None else f"{100 * v:.1f}"


def markdown(out: dict) -> str:
    """The localization section of docs/results.md from this script's JSON."""
    L = [LOC_BEGIN, "## Localization under odometry drift (`python benchmarks/localization.py`)", "",
         "Map of each run from the recorded pose (paper protocol); the same run with sensor seed 1 localized",
         "against it from drifting odometry (`topomem eval RUN --map MAP --odometry-noise L`), scored against",
         "ground truth. Unknown start: 20 seeded starts at random frames, 100 frames each, odometry moved by a",
         "random rigid transform (`--start unknown`); relocalized = within 0.5 m for 20 frames in a row from",
         "frame 30 at the latest. Targets: >= 95 % within 0.25 m and median <= 0.1 m (noise 1 and 3),",
         ">= 95 % of starts relocalized, >= 90 % within 0.25 m at night and in sun.", "",
         "| run | places | noise 1: within 0.25 m % | median m | raw odometry median m | noise 3: within 0.25 m % | median m | night % | sunny % | unknown start: relocalized within 30 frames | false localized %: noise 1 / unknown starts | ms/frame |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    cold = {k: v for k, v in out.items() if "noise1" in v}
    for k, v in cold.items():
        n1, n3 = v["noise1"], v["noise3"]
        L.append(f"| {k} | {v['places']} | {pct(n1['accuracy_0.25m'])} | {n1['median_error_m']:.3f} | "
                 f"{n1['odometry_median_error_m']:.2f} | {pct(n3['accuracy_0.25m'])} | {n3['median_error_m']:.3f} | "
                 f"{pct(v['night']['accuracy_0.25m'])} | {pct(v['sunny']['accuracy_0.25m'])} | "
                 f"{100 * v['unknown_start']['relocalized_within_30']:.0f} % | {pct(n1['false_localized_share'])} / "
                 f"{pct(v['unknown_start'].get('false_localized_share'))} | "
                 f"{n1['ms_per_frame_median']:.2f} |")
    cross = {k: v for k, v in out.items() if " on " in k}
    if cross:
        L += ["", "Cross-run, noise 1, unknown start (target: >= 90 % of on-map frames within 0.5 m):", "",
              "| run on map | on-map frames within 0.5 m % | all frames within 0.5 m % | median m | relocalized after frames | label accuracy % |",
              "|---|---|---|---|---|---|"]
        for k, v in cross.items():
            L.append(f"| {k} | {pct(v['accuracy_0.5m_on_map'])} | {pct(v['accuracy_0.5m'])} | {v['median_error_m']:.2f} | "
                     f"{v['relocalized_after_frames']} | {pct(v['label_accuracy'])} |")
    L += ["", "## Mapping from drifting odometry (noise 1)", "",
          "`topomem map RUN --odometry-noise 1`: the memory learns at its own map-frame estimate (dead reckoning",
          "with loop closure, docs/localization.md). accuracy 0.25 m: each frame's winning place's ground-truth",
          "position (the mean true position of the frames it won) within 0.25 m of the frame's true pose. Targets:",
          ">= 95 % and map ATE <= 0.2 m (COLD); office: places after lap 10 <= 1.15 x after lap 2, ATE <= 0.15 m.", "",
          "| run | places (recorded pose) | places (noise 1) | pose-graph re-solves | frames matched to old laser hits | accuracy 0.25 m % | map ATE m |",
          "|---|---|---|---|---|---|---|"]
    for k, v in cold.items():
        m = v["mapping_noise1"]
        L.append(f"| {k} | {v['places']} | {m['places']} | {m['closures']} | {m.get('hit_matches', 'n/a')} | "
                 f"{pct(m['accuracy_0.25m'])} | "
                 f"{m['map_ate_m']:.2f} |")
    for k, v in out.items():
        if k.startswith("sim:office"):
            L += ["", f"`{k}` (noise 1, {v['frames']} frames, {v['frames_per_lap']} a lap): places after each lap "
                  f"{v['places_after_lap']}; lap 10 / lap 2 = {v['ratio_last_to_lap2']:.3f}; map ATE {v['map_ate_m']:.3f} m; "
                  f"{v['closures']} pose-graph re-solves; {v.get('hit_matches', 'n/a')} frames matched to old laser hits; accuracy 0.25 m {pct(v['accuracy_0.25m'])} %; "
                  f"learning pass {v['seconds']:.0f} s."]
    L.append(LOC_END)
    return "\n".join(L)


def write_results(out: dict, path: Path = Path("docs/results.md")) -> None:
    text = path.read_text() if path.is_file() else "# Results\n"
    sec = markdown(out)
    if LOC_BEGIN in text and LOC_END in text:
        text = text[: text.index(LOC_BEGIN)] + sec + text[text.index(LOC_END) + len(LOC_END):]
    elif "## Reading" in text:
        i = text.index("## Reading")
        text = text[:i] + sec + "\n\n" + text[i:]
    else:
        text = text.rstrip() + "\n\n" + sec + "\n"
    path.write_text(text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", default=",".join(RUNS))
    ap.add_argument("--json", default=None)
    ap.add_argument("--skip-office", action="store_true")
    ap.add_argument("--skip-cold", action="store_true")
    ap.add_argument("--laps", type=int, default=10)
    ap.add_argument("--markdown", default=None, help="write the tables of this JSON into docs/results.md")
    a = ap.parse_args(argv)
    if a.markdown:
        write_results(json.loads(Path(a.markdown).read_text()))
        return 0
    out: dict = {}
    maps = {}
    if not a.skip_cold:
        for spec in a.runs.split(","):
            maps[spec] = run_cold(spec, out)
        fz = Featurizer(seed=0)
        for run, on in CROSS:
            if on in maps:
                recs = with_odometry(records(str(DATA / run), "cloudy", 1, fz), 1, 1)
                out[f"{run} on {on}"] = localize(maps[on], recs, start="unknown", seed=1)
                print(run, "on", on, json.dumps(out[f"{run} on {on}"]), flush=True)
    if not a.skip_office:
        run_office(out, a.laps)
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
