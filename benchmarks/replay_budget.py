"""Accuracy of the five shared COLD runs (paper protocol) under each engine and replay schedule.

Run: python benchmarks/replay_budget.py [--data ../shared/data] [--out out/replay_budget] [--json]
Each row is one `topomem map` of a COLD run. Configurations:
  reference, all at once   engine numpy,   replay_budget -1 (topomem 0.1: the batch's last frame replays)
  numba32, all at once     engine numba32, replay_budget -1 (the float32 distance pass alone)
  numba32, spread          engine numba32, replay_budget 0  (the defaults)
Two runs go at a time (two cores).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

RUNS = ("freiburg/seq1_cloudy1", "freiburg/seq2_cloudy1", "freiburg/seq3_cloudy1",
        "saarbruecken/seq1_cloudy1", "saarbruecken/seq2_cloudy1")
CONFIGS = {
    "reference, all at once": ("numpy", -1),
    "numba32, all at once": ("numba32", -1),
    "numba32, spread": ("numba32", 0),
}


def run(job):
    name, run_name, engine, budget, data, out = job
    folder = out / name.replace(", ", "_").replace(" ", "_") / run_name
    folder.mkdir(parents=True, exist_ok=True)
    cfg = folder / "config.json"
    cfg.write_text(json.dumps({"replay_budget": budget}))
    env = dict(os.environ, TOPOMEM_ENGINE=engine)
    subprocess.run([sys.executable, "-m", "topomem", "map", str(data / "cold" / run_name), "--out", str(folder),
                    "--config", str(cfg)], check=True, stdout=subprocess.DEVNULL, env=env)
    return json.loads((folder / "metrics.json").read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    ap.add_argument("--out", default="out/replay_budget")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    data, out = Path(a.data), Path(a.out)
    jobs = [(name, r, eng, budget, data, out) for name, (eng, budget) in CONFIGS.items() for r in RUNS]
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(run, jobs))
    rows = []
    for (name, r, *_), m in zip(jobs, results):
        rows.append({"config": name, "run": r, "frames": m["frames"], "epmn_nodes": m["epmn"]["nodes"],
                     "acc_epmn_0.1m": m["epmn"]["accuracy_0.1m"], "acc_smn": m["smn"]["label_accuracy"],
                     "smn_nodes": m["smn"]["nodes"], "ms_per_frame_median": m["timing"]["ms_per_frame_median"],
                     "ms_per_frame_p99": m["timing"]["ms_per_frame_p99"]})
    if a.json:
        for row in rows:
            print(json.dumps(row))
        return
    ref = {row["run"]: row for row in rows if row["config"] == "reference, all at once"}
    print("| run | configuration | EPMN nodes | acc EPMN 0.1 m % | change | acc SMN % | change | SMN nodes | "
          "ms/frame median | p99 |")
    print("|" + "---|" * 10)
    for row in rows:
        r0 = ref[row["run"]]
        print(f"| {row['run']} | {row['config']} | {row['epmn_nodes']} | {100 * row['acc_epmn_0.1m']:.1f} | "
              f"{100 * (row['acc_epmn_0.1m'] - r0['acc_epmn_0.1m']):+.1f} | {100 * row['acc_smn']:.1f} | "
              f"{100 * (row['acc_smn'] - r0['acc_smn']):+.1f} | {row['smn_nodes']} | "
              f"{row['ms_per_frame_median']:.2f} | {row['ms_per_frame_p99']:.2f} |")


if __name__ == "__main__":
    main()
