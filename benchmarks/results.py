"""Regenerate docs/results.md: the paper's protocol on the shared COLD runs and laser logs.

Run: python benchmarks/results.py [--data ../shared/data] [--out out/results]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

PAPER = {  # Table 3, cloudy 1-3 of each lab: acc EPMN %, acc SMN %
    "freiburg/seq1_cloudy1": (94.0, 94.4), "freiburg/seq2_cloudy1": (94.0, 96.4),
    "freiburg/seq3_cloudy1": (91.4, 94.3), "saarbruecken/seq1_cloudy1": (91.5, 92.0),
    "saarbruecken/seq2_cloudy1": (82.1, 83.0),
}


def run(args: list[str]) -> dict:
    subprocess.run([sys.executable, "-m", "topomem", *args], check=True, stdout=subprocess.DEVNULL)
    out = Path(args[args.index("--out") + 1])
    return json.loads((out / "metrics.json").read_text())


def row(name, m, paper=None):
    e, s = m["epmn"], m["smn"]
    la = "n/a" if s["label_accuracy"] is None else f"{100 * s['label_accuracy']:.1f}"
    p = f"{paper[0]:.1f} / {paper[1]:.1f}" if paper else ""
    ref = m.get("reference_topomap_nodes") or ""
    return (f"| {name} | {m['frames']} | {e['nodes']} ({e['nodes'] / m['frames']:.2f}/frame) | {ref} | {e['tqe']:.3f} | "
            f"{s['tqe']:.3f} | {100 * e['accuracy_0.1m']:.1f} | {100 * e['accuracy_0.25m']:.1f} | {la} | {s['nodes']} | "
            f"{p} | {m['timing']['ms_per_frame_median']:.2f} |")


HEAD = ("| run | frames | EPMN nodes | reference topomap nodes | TQE EPMN | TQE SMN | acc EPMN 0.1 m % | "
        "acc EPMN 0.25 m % | acc SMN % | SMN nodes | paper EPMN / SMN % | ms/frame |\n|" + "---|" * 12)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    ap.add_argument("--out", default="out/results")
    ap.add_argument("--all", action="store_true", help="also sunny, night, drift and cross-run (slow)")
    a = ap.parse_args()
    data, out = Path(a.data), Path(a.out)
    seqs = list(PAPER)
    lines = ["# Results", "", "Regenerate with `python benchmarks/results.py` (writes this file).", ""]
    for title, extra in (("Paper protocol (cloudy rendering, recorded pose as odometry)", []),
                         ("Sunny rendering", ["--condition", "sunny"]),
                         ("Night rendering", ["--condition", "night"]),
                         ("Odometry drift (level 1: ~2 % of distance), scored on ground truth", ["--odometry-noise", "1"]))[
                         : None if a.all else 1]:
        lines += [f"## {title}", "", HEAD]
        for s in seqs:
            tag = s.replace("/", "_") + "_" + "_".join(extra).replace("-", "")
            m = run(["map", str(data / "cold" / s), "--out", str(out / tag), *extra])
            lines.append(row(s, m, PAPER[s] if not extra else None))
            print(lines[-1], flush=True)
        lines.append("")
    lines += ["## Cross-run localization (map one run, `eval` another of the same lab)", "", HEAD]
    for lab, a_, b_ in (("freiburg", "seq1_cloudy1", "seq2_cloudy1"),) if a.all else ():
        m = run(["eval", str(data / "cold" / lab / b_), "--map", str(out / f"{lab}_{a_}_" / "map.db"),
                 "--out", str(out / f"eval_{lab}_{b_}_on_{a_}")])
        lines.append(row(f"{lab}/{b_} on map of {a_}", m))
    lines += ["", "## Laser logs (CARMEN, laser features, corrected pose as position)", "", HEAD]
    for log in ("intel-corrected.log.gz", "freiburg-079-corrected.log.gz"):
        m = run(["map", str(data / "carmen" / log), "--out", str(out / log.split(".")[0])])
        lines.append(row(log, m))
        print(lines[-1], flush=True)
    Path("docs/results.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
