"""Regenerate docs/results.md: the paper's protocol on the shared COLD runs and laser logs.

Run: python benchmarks/results.py [--data ../shared/data] [--out out/results] [--quick | --vision]
--quick runs only the paper protocol and the laser logs. --vision runs only the vision tables (the
paper protocol with a blind camera beside the camera, and camera-only localization of another run
of the same lab from an unknown start, camera and blind) and writes them between the file's vision
markers, keeping the rest. Two runs go at a time (two cores).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

PAPER = {  # Table 3 rows of the same names: acc EPMN %, acc SMN %
    "freiburg/seq1_cloudy1": (94.0, 94.4), "freiburg/seq2_cloudy1": (94.0, 96.4),
    "freiburg/seq3_cloudy1": (91.4, 94.3), "saarbruecken/seq1_cloudy1": (91.5, 92.0),
    "saarbruecken/seq2_cloudy1": (82.1, 83.0),
}
CROSS = [("freiburg", "seq1_cloudy1", "seq2_cloudy1"), ("freiburg", "seq1_cloudy1", "seq3_cloudy1"),
         ("freiburg", "seq2_cloudy1", "seq1_cloudy1"), ("saarbruecken", "seq1_cloudy1", "seq2_cloudy1"),
         ("saarbruecken", "seq2_cloudy1", "seq1_cloudy1")]
LOGS = ("intel-corrected.log.gz", "freiburg-079-corrected.log.gz")
# camera-only cross-run localization: (lab, the map's run, the run localized on it)
VISION_CROSS = [("freiburg", "seq1_cloudy1", "seq2_cloudy1"), ("saarbruecken", "seq2_cloudy1", "seq1_cloudy1")]
VIS_BEGIN, VIS_END = "<!-- vision:begin -->", "<!-- vision:end -->"

HEAD = ("| run | frames | EPMN nodes | reference topomap nodes | TQE EPMN | TQE SMN | acc EPMN 0.1 m % | "
        "acc EPMN 0.25 m % | acc SMN % | SMN nodes | paper EPMN / SMN % | ms/frame |\n|" + "---|" * 12)
HEAD_EVAL = ("| run | map | frames | on the map % | a place within 0.1 m % | acc EPMN 0.1 m % (on the map) | "
             "acc EPMN 0.25 m % | acc SMN % | ms/frame |\n|" + "---|" * 9)


def run(args: list[str]) -> dict:
    subprocess.run([sys.executable, "-m", "topomem", *args], check=True, stdout=subprocess.DEVNULL)
    out = Path(args[args.index("--out") + 1])
    return json.loads((out / "metrics.json").read_text())


def pct(v) -> str:
    return "n/a" if v is None else f"{100 * v:.1f}"


def row(name: str, m: dict, paper=None) -> str:
    e, s = m["epmn"], m["smn"]
    p = f"{paper[0]:.1f} / {paper[1]:.1f}" if paper else ""
    ref = m.get("reference_topomap_nodes") or ""
    return (f"| {name} | {m['frames']} | {e['nodes']} ({e['nodes'] / m['frames']:.2f}/frame) | {ref} | {e['tqe']:.3f} | "
            f"{s['tqe']:.3f} | {pct(e['accuracy_0.1m'])} | {pct(e['accuracy_0.25m'])} | {pct(s['label_accuracy'])} | "
            f"{s['nodes']} | {p} | {m['timing']['ms_per_frame_median']:.2f} |")


def row_eval(name: str, map_name: str, m: dict) -> str:
    e, s = m["epmn"], m["smn"]
    return (f"| {name} | {map_name} | {m['frames']} | {pct(e.get('on_map_share'))} | "
            f"{pct(e.get('place_within_0.1m_share'))} | {pct(e['accuracy_0.1m'])} "
            f"({pct(e.get('accuracy_0.1m_on_map'))}) | {pct(e['accuracy_0.25m'])} | {pct(s['label_accuracy'])} | "
            f"{m['timing']['ms_per_frame_median']:.2f} |")


def targets(results: dict[str, dict]) -> list[str]:
    """Which paper-protocol rows meet the issue's targets, said plainly."""
    lines = []
    for name, m in results.items():
        e, s = m["epmn"], m["smn"]
        missed = []
        if e["accuracy_0.1m"] < 0.95:
            missed.append(f"EPMN {pct(e['accuracy_0.1m'])} % < 95 %")
        if s["label_accuracy"] is not None and s["label_accuracy"] < 0.95:
            missed.append(f"SMN {pct(s['label_accuracy'])} % < 95 %")
        if e["nodes"] >= m["frames"] / 3:
            missed.append(f"{e['nodes']} nodes >= a third of {m['frames']} frames")
        lines.append(f"- {name}: " + ("all targets met" if not missed else "missed: " + "; ".join(missed)))
    return lines


def reading(data: Path, quick: bool) -> list[str]:
    """Facts from the data that explain the rows (computed here, not typed in)."""
    import numpy as np

    from topomem.io.datasets.sources import read_carmen
    from topomem.sim.motion import read_places_lst

    out = ["- The SMN's regions are 5-10 % as many as the EPMN's places; the reference topomaps",
           "  place a node about every metre, ours about every 0.15 m, which 0.1 m localization needs."]
    for log in LOGS:
        d = read_carmen(data / "carmen" / log)
        step = np.linalg.norm(np.diff(d["poses"][:, :2], axis=0), axis=1)
        med = float(np.median(step))
        line = f"- {log}: median {med:.2f} m between scans ({np.median(np.diff(d['times'])):.2f} s)."
        if med > 0.2:
            line += (" A place is inserted halfway between a scan and its nearest place, so with scans this far"
                     " apart 0.1 m cannot be reached; 0.25 m is the fair figure.")
        out.append(line + " Without labels the SMN drops its label test (SPEC 3) and grows like the EPMN.")
    if not quick:
        labels = {s: set(read_places_lst(data / "cold" / s / "places.lst")[2]) for s in PAPER}
        for lab, m_, r_ in CROSS:
            a, b = labels[f"{lab}/{m_}"], labels[f"{lab}/{r_}"]
            new = sorted(b - a)
            if new:
                out.append(f"- {lab}/{r_} has labels the map of {m_} never saw: {', '.join(new)}; "
                           "the SMN cannot name those rooms.")
        out += ["- Cross-run: the other run drives other lines through the same rooms, so for many frames the",
                "  map has no place within 0.1 m; the 0.1 m accuracy is to be read against that bound.",
                "- Drift: scored with each place's ground-truth position (the mean true position of the",
                "  frames it won). Drifting odometry smears a place over the true positions of its frames,",
                "  which costs 0.1 m accuracy but little at 0.25 m."]
    return out


def vision(data: Path, out: Path) -> list[str]:
    """The vision tables: what the images add (docs/vision.md). Blind: one fixed image a frame."""
    cold = lambda s: str(data / "cold" / s)
    jobs = {}
    for cam in ("easy", "blind"):
        for s in PAPER:
            jobs[f"map:{cam}:{s}"] = ["map", cold(s), "--camera", cam, "--out", str(out / "vision" / cam / s)]
    with ThreadPoolExecutor(2) as pool:
        done = dict(zip(jobs, pool.map(run, jobs.values())))
    ejobs = {}
    for cam in ("easy", "blind"):
        for lab, m_, r_ in VISION_CROSS:
            ejobs[f"cross:{cam}:{lab}/{r_}:{m_}"] = [
                "eval", cold(f"{lab}/{r_}"), "--map", str(out / "vision" / cam / f"{lab}/{m_}" / "map.db"),
                "--camera", cam, "--sensors", "camera", "--odometry-noise", "1", "--start", "unknown",
                "--out", str(out / "vision" / "cross" / cam / lab / f"{r_}_on_{m_}")]
    with ThreadPoolExecutor(2) as pool:
        evals = dict(zip(ejobs, pool.map(run, ejobs.values())))
    L = [VIS_BEGIN, "## What the images add: the same runs with a blind camera (`--vision`)", "",
         "Blind: one fixed image on every frame (`--camera blind`), everything else the same. The paper",
         "protocol feeds the recorded position with every frame, so its figures stand without vision;",
         "the camera's share is the gap to the blind row.", "",
         "| run | camera | EPMN nodes | acc EPMN 0.1 m % | acc SMN % | SMN nodes |", "|---|---|---|---|---|---|"]
    for s in PAPER:
        for cam in ("easy", "blind"):
            m = done[f"map:{cam}:{s}"]
            L.append(f"| {s} | {cam} | {m['epmn']['nodes']} | {pct(m['epmn']['accuracy_0.1m'])} | "
                     f"{pct(m['smn']['label_accuracy'])} | {m['smn']['nodes']} |")
    L += ["", "Camera only (`--sensors camera`: no scan reaches the memory), another run of the same lab",
          "localized on the map from an unknown start with odometry noise 1 (target: >= 80 % of on-map",
          "frames within 0.5 m). False: frames reported localized while more than 0.5 m off.", "",
          "| run on map | camera | on-map frames within 0.5 m % | median m | localized % | false localized % | "
          "relocalized after frames |", "|---|---|---|---|---|---|---|"]
    for lab, m_, r_ in VISION_CROSS:
        for cam in ("easy", "blind"):
            loc = evals[f"cross:{cam}:{lab}/{r_}:{m_}"]["localization"]
            med = loc.get("median_error_m")
            L.append(f"| {lab}/{r_} on {lab}/{m_} | {cam} | {pct(loc.get('accuracy_0.5m_on_map'))} | "
                     f"{'n/a' if med is None else f'{med:.2f}'} | {pct(loc.get('localized_share'))} | "
                     f"{pct(loc.get('false_localized_share'))} | {loc.get('relocalized_after_frames')} |")
    return L + [VIS_END]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    ap.add_argument("--out", default="out/results")
    ap.add_argument("--quick", action="store_true", help="paper protocol and laser logs only")
    ap.add_argument("--vision", action="store_true", help="only the blind and camera-only tables")
    a = ap.parse_args()
    data, out = Path(a.data), Path(a.out)
    if a.vision:
        doc = Path("docs/results.md")
        old = doc.read_text()
        table = "\n".join(vision(data, out))
        if VIS_BEGIN in old and VIS_END in old:
            new = old[: old.index(VIS_BEGIN)] + table + old[old.index(VIS_END) + len(VIS_END):]
        else:  # before the reading notes
            at = old.index("## Reading") if "## Reading" in old else len(old)
            new = old[:at] + table + "\n\n" + old[at:]
        doc.write_text(new)
        print(table)
        return
    cold = lambda s: str(data / "cold" / s)
    jobs: dict[str, list[str]] = {}
    sections = [("paper", []), ("sunny", ["--condition", "sunny"]), ("night", ["--condition", "night"]),
                ("drift", ["--odometry-noise", "1"])]
    for sec, extra in sections[: 1 if a.quick else None]:
        for s in PAPER:
            jobs[f"{sec}:{s}"] = ["map", cold(s), "--out", str(out / sec / s), *extra]
    for log in LOGS:
        jobs[f"log:{log}"] = ["map", str(data / "carmen" / log), "--out", str(out / "logs" / log)]
    with ThreadPoolExecutor(2) as pool:
        done = dict(zip(jobs, pool.map(run, jobs.values())))
    evals: dict[str, tuple[str, dict]] = {}
    if not a.quick:
        ejobs = {}
        for s in PAPER:  # the cloudy map, localizing the same run rendered at night and in sun
            for cond in ("night", "sunny"):
                ejobs[f"light:{s}:{cond}"] = (f"{s} ({cond})", f"{s} (cloudy)", ["eval", cold(s), "--map",
                                              str(out / "paper" / s / "map.db"), "--condition", cond,
                                              "--out", str(out / "light" / cond / s)])
        for lab, m_, r_ in CROSS:
            ejobs[f"cross:{lab}/{r_}:{m_}"] = (f"{lab}/{r_}", f"{lab}/{m_}", ["eval", cold(f"{lab}/{r_}"), "--map",
                                               str(out / "paper" / f"{lab}/{m_}" / "map.db"),
                                               "--out", str(out / "cross" / lab / f"{r_}_on_{m_}")])
        with ThreadPoolExecutor(2) as pool:
            res = list(pool.map(run, [j[2] for j in ejobs.values()]))
        evals = {k: (j[0], j[1], r) for (k, j), r in zip(ejobs.items(), res)}

    L = ["# Results", "",
         "Regenerate with `python benchmarks/results.py` (this file; `--quick` for the paper protocol and the",
         "laser logs only). Every row is one `topomem map` or `topomem eval` with `MemoryParams()` defaults",
         "(docs/model-choices.md); output folders under `out/results/`.",
         "",
         "The shared COLD folders hold no images: the camera is simulated along the real trajectory in",
         "the real occupancy map (64 x 48, random-weight CNN features), with the real place labels of",
         "places.lst. Positions are places.lst's, which the runs of one lab share. Paper columns: Table 3's",
         "EPMN / SMN accuracy for the sequence of the same name (recorded images, so not the same input).",
         "", "## Paper protocol (cloudy rendering, recorded pose as odometry)", "", HEAD]
    paper_rows = {}
    for s in PAPER:
        m = done[f"paper:{s}"]
        paper_rows[s] = m
        L.append(row(s, m, PAPER[s]))
    L += ["", "Targets (EPMN >= 95 % at 0.1 m, SMN >= 95 %, fewer nodes than a third of the frames):", ""]
    L += targets(paper_rows)
    if not a.quick:
        for sec, title in (("sunny", "Sunny rendering (map learned in sun)"),
                           ("night", "Night rendering (map learned at night)"),
                           ("drift", "Odometry drift (level 1, about 2 % of distance), scored on ground truth")):
            L += ["", f"## {title}", "", HEAD]
            L += [row(s, done[f"{sec}:{s}"]) for s in PAPER]
        L += ["", "## Across lighting: the cloudy map localizing the same run at night and in sun", "", HEAD_EVAL]
        L += [row_eval(n, mp, m) for k, (n, mp, m) in evals.items() if k.startswith("light:")]
        L += ["", "## Cross-run: a map of one run localizing another run of the same lab", "",
              "A frame is on the map when a place lies within 0.5 m of it; the other runs also drive where",
              "the map's run never went. \"A place within 0.1 m\" is the share of frames for which the map has",
              "any place within 0.1 m: the bound on the 0.1 m accuracy.", "", HEAD_EVAL]
        L += [row_eval(n, mp, m) for k, (n, mp, m) in evals.items() if k.startswith("cross:")]
    L += ["", "## Laser logs (CARMEN; laser features; corrected pose as position; no labels)", "", HEAD]
    L += [row(log, done[f"log:{log}"]) for log in LOGS]
    # the localization tables come from benchmarks/localization.py, the vision tables from --vision; keep them
    old = Path("docs/results.md").read_text() if Path("docs/results.md").is_file() else ""
    for begin, end in ((LOC_BEGIN, LOC_END), (VIS_BEGIN, VIS_END)):
        if begin in old and end in old:
            L += ["", old[old.index(begin): old.index(end) + len(end)]]
    L += ["", "## Reading", ""] + reading(data, a.quick)
    Path("docs/results.md").write_text("\n".join(L) + "\n")
    print("\n".join(L))


LOC_BEGIN, LOC_END = "<!-- localization:begin -->", "<!-- localization:end -->"


if __name__ == "__main__":
    main()
