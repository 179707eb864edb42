"""`topomem bench`: one row of figures per world, over many worlds, in parallel.

Per world (`bench_world`), with the sensors and camera asked for:

- **paper**: one learning pass with the recorded pose, then the frozen scoring pass (SPEC 5):
  `epmn_accuracy_0.1m`, `smn_label_accuracy`, `places`.
- **tracking**: the same run localized on that map from a known start with wheel odometry at
  `odometry_noise` (the run's own images, the odometry drawn as the source draws it):
  `track_accuracy_0.25m`, `track_false_localized`.
- **unknown starts**: `starts` kidnapped starts at seeded frames of the same run (the odometry moved
  by a seeded rigid transform, the belief spread over the map), each scored over `start_frames`
  frames: `reloc_within_30` (the share of starts relocalized, as `metrics.relocalized_after`,
  within 30 frames), `reloc_false_localized` (frames reported localized while more than 0.5 m off).
- **second run**: the world toured again with another sensor seed (other people, other noise),
  unknown start: `run2_accuracy_0.5m_on_map`, `run2_false_localized`.
- **navigation**: `tasks` closed-loop tasks (`topomem.nav.bench`) at `odometry_noise`:
  `nav_success`, `nav_length_ratio`, `nav_collisions`.

Ground truth is read only to score. A world's row depends on the world and the settings only, so
rows are the same serially, with joblib workers (`jobs`) and on a Dask cluster (`scheduler`);
`seconds` (wall time) is the one column that is not.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
import math
import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

RELOC_FRAMES = 30  # an unknown start counts as relocalized within this many frames
MAX_WORLDS = 10_000

# the columns of worlds.csv, in order
COLUMNS = ("world", "camera", "sensors", "odometry_noise", "frames", "places", "epmn_accuracy_0.1m",
           "smn_label_accuracy", "track_accuracy_0.25m", "track_false_localized", "starts", "reloc_within_30",
           "reloc_median_frames", "reloc_false_localized", "reloc_localized_share", "run2_frames",
           "run2_accuracy_0.5m_on_map", "run2_false_localized", "run2_localized_share", "nav_tasks", "nav_success",
           "nav_length_ratio", "nav_collisions", "seconds")
# the columns a summary averages (higher is better unless named in LOWER_BETTER)
MEANS = ("epmn_accuracy_0.1m", "smn_label_accuracy", "track_accuracy_0.25m", "track_false_localized",
         "reloc_within_30", "reloc_false_localized", "run2_accuracy_0.5m_on_map", "run2_false_localized",
         "nav_success", "nav_length_ratio", "nav_collisions")
LOWER_BETTER = {"track_false_localized", "reloc_false_localized", "run2_false_localized", "nav_length_ratio",
                "nav_collisions"}


@dataclass(frozen=True)
class BenchConfig:
    """What every world of a bench is run with. camera: the simulated camera's mode (None: the
    source's default); sensors: topomem.io.sensing (None: what the source has); max_frames: score
    only the first this many frames of each run (None: all; for small benches); nav_steps: the
    step budget of a navigation task (None: nav.bench's)."""

    camera: str | None = None
    sensors: str | None = None
    odometry_noise: float = 1.0
    tasks: int = 10
    starts: int = 10
    start_frames: int = 60
    run2_seed: int = 1
    seed: int = 0
    max_frames: int | None = None
    nav_steps: int | None = None

    def validate(self) -> None:
        from topomem.io.sensing import check_sensors

        check_sensors(self.sensors)
        if not (math.isfinite(self.odometry_noise) and 0 <= self.odometry_noise <= 100):
            raise ValueError(f"odometry noise must be in [0, 100], got {self.odometry_noise}")
        for name in ("tasks", "starts"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 10_000:
                raise ValueError(f"{name} must be an integer in [0, 10000], got {v!r}")
        if not isinstance(self.start_frames, int) or self.start_frames < RELOC_FRAMES + 20:
            raise ValueError(f"start_frames must be >= {RELOC_FRAMES + 20} (relocalized within {RELOC_FRAMES} "
                             f"frames, then held for 20), got {self.start_frames!r}")
        if self.max_frames is not None and self.max_frames < 10:
            raise ValueError(f"max_frames must be >= 10, got {self.max_frames}")
        if self.nav_steps is not None and not 1 <= self.nav_steps <= 100_000:
            raise ValueError(f"nav_steps must be 1..100000, got {self.nav_steps}")
        if self.run2_seed == self.seed:
            raise ValueError("the second run needs a sensor seed of its own (run2_seed != seed)")


# ----------------------------------------------------------------- worlds
_RANGE = re.compile(r"^seed=(\d+)-(\d+)$")


def expand_worlds(specs) -> list[str]:
    """WORLDS as given, with a seed range (sim:building:seed=1000-1019) made one spec a seed.
    ValueError on an empty list, a backward range or too many worlds."""
    out: list[str] = []
    for spec in specs:
        parts = spec.split(":")
        hits = [i for i, p in enumerate(parts) if _RANGE.match(p.strip())]
        if not hits:
            out.append(spec)
            continue
        i = hits[0]
        lo, hi = (int(v) for v in _RANGE.match(parts[i].strip()).groups())
        if hi < lo:
            raise ValueError(f"bad world {spec!r}: the seed range {lo}-{hi} runs backwards")
        if hi - lo + 1 + len(out) > MAX_WORLDS:
            raise ValueError(f"too many worlds: at most {MAX_WORLDS}")
        for s in range(lo, hi + 1):
            out.append(":".join(parts[:i] + [f"seed={s}"] + parts[i + 1:]))
    if not out:
        raise ValueError("no worlds given")
    if len(out) > MAX_WORLDS:
        raise ValueError(f"too many worlds: at most {MAX_WORLDS}")
    return out


def _open(spec: str, cfg: BenchConfig, seed: int, odometry_noise: float = 0.0):
    from topomem.io.datasets import open_source
    from topomem.io.sensing import with_sensors

    source = open_source(spec, odometry_noise=odometry_noise, seed=seed, camera=cfg.camera or "easy")
    if cfg.max_frames is not None and source.n_frames > cfg.max_frames:
        frames, n = source.frames, cfg.max_frames
        source = dataclasses.replace(source, n_frames=n, frames=lambda: itertools.islice(frames(), n))
    return with_sensors(source, cfg.sensors)


# ----------------------------------------------------------------- one world
def _localize(mem, frames, featurizer, move, nodes) -> dict:
    """The frozen map's estimate of each frame from odometry (moved by `move`: an unknown start),
    scored against ground truth (metrics.localization_metrics), with the per-frame errors."""
    from topomem.eval.metrics import Scoring, TimeStats, localization_metrics, row_columns, score_frames

    mem.reset_context()
    if move is not None:
        mem.relocalize(None)
    rows: list[dict] = []
    score_frames(mem, iter(frames), featurizer, Scoring(use_odometry=True, move=move), (rows, lambda r: None, TimeStats(), None))
    cols = row_columns(rows)
    out = localization_metrics(cols, nodes)
    out["error_m"] = np.hypot(cols["est_x"] - cols["true_x"], cols["est_y"] - cols["true_y"])
    out["localized"] = cols["localized"]
    return out


def _with_odometry(records: list, noise: float, seed: int) -> list:
    """The frames with the wheel odometry a source at `noise` draws for them (sim.Odometry, seeded
    as sim.stream.simulate seeds it): the same images and scans, a drifting odometry."""
    from topomem.sim.sensors import Odometry

    poses = np.array([r.pose for r in records])
    odo = (Odometry.level(noise) if noise else Odometry()).run(poses, np.random.Generator(np.random.PCG64([seed, 7])))
    return [dataclasses.replace(r, odometry=odo[i]) for i, r in enumerate(records)]


def bench_world(spec: str, cfg: BenchConfig) -> dict:
    """One world's row (COLUMNS)."""
    from topomem.memory import Memory
    from topomem.eval.metrics import Featurizer, chunks, inference_pass, learn_pass, relocalized_after, unknown_start_transform
    from topomem.nav.bench import LearnedWorld, make_tasks, run_task, summarize

    cfg.validate()
    t0 = time.perf_counter()
    source, use = _open(spec, cfg, cfg.seed)
    mem = Memory(seed=cfg.seed)
    featurizer = Featurizer("auto", seed=mem.seed)
    learned = learn_pass(mem, source, featurizer, False)
    try:
        paper, _ = inference_pass(mem, source, learned, featurizer, False)
        records = list(learned.records)
    finally:
        learned.records.close()
    ep = mem.episodic
    nodes = ep.positions(ep.live_slots())
    row: dict = {"world": spec, "camera": cfg.camera or source.info.get("camera", "easy"),
                 "sensors": use.name or cfg.sensors, "odometry_noise": cfg.odometry_noise,
                 "frames": len(records), "places": paper["epmn"]["nodes"],
                 "epmn_accuracy_0.1m": paper["epmn"]["accuracy_0.1m"],
                 "smn_label_accuracy": paper["smn"]["label_accuracy"]}
    drifting = _with_odometry(records, cfg.odometry_noise, cfg.seed)
    # the same run, a known start, drifting odometry
    tr = _localize(mem, drifting, featurizer, None, nodes)
    row["track_accuracy_0.25m"] = tr["accuracy_0.25m"]
    row["track_false_localized"] = tr["false_localized_share"]
    # kidnapped starts at seeded frames of the same run
    rng = np.random.Generator(np.random.PCG64([cfg.seed, 0xBE4C]))
    n = len(drifting)
    span = min(cfg.start_frames, n)
    firsts = sorted(int(v) for v in rng.integers(0, max(1, n - span + 1), cfg.starts)) if cfg.starts else []
    reloc, wrong, said, total = [], 0, 0, 0
    for k, a in enumerate(firsts):
        res = _localize(mem, drifting[a:a + span], featurizer, unknown_start_transform(1000 * cfg.seed + k), nodes)
        r = relocalized_after(res["error_m"])
        reloc.append(r)
        wrong += int(np.sum(res["localized"] & (res["error_m"] > 0.5)))
        said += int(np.sum(res["localized"]))
        total += res["error_m"].size
    hits = [r for r in reloc if r is not None and r <= RELOC_FRAMES]
    row["starts"] = len(firsts)
    row["reloc_within_30"] = len(hits) / len(firsts) if firsts else None
    found = [r for r in reloc if r is not None]
    row["reloc_median_frames"] = float(np.median(found)) if found else None
    row["reloc_false_localized"] = wrong / total if total else None
    row["reloc_localized_share"] = said / total if total else None
    # a second run of the world: other sensor noise and people, an unknown start
    src2, _ = _open(spec, cfg, cfg.run2_seed, cfg.odometry_noise)
    frames2 = [dataclasses.replace(f, image=None, features=fv) for chunk in chunks(src2.frames(), 32)
               for f, fv in zip(chunk, featurizer.batch(chunk))]
    r2 = _localize(mem, frames2, featurizer, unknown_start_transform(cfg.run2_seed), nodes)
    row["run2_frames"] = len(frames2)
    row["run2_accuracy_0.5m_on_map"] = r2.get("accuracy_0.5m_on_map")
    row["run2_false_localized"] = r2["false_localized_share"]
    row["run2_localized_share"] = r2["localized_share"]
    # navigation on the learned map
    if cfg.tasks:
        w = LearnedWorld(source.name, mem, source.world, featurizer, np.array([r.pose for r in records]),
                         [r.label for r in records], camera=cfg.camera or "easy", sensors=use.name or cfg.sensors)
        outcomes = [run_task(w, t, cfg.odometry_noise, seed=cfg.seed * 1000 + k + 1, max_steps=cfg.nav_steps)
                    for k, t in enumerate(make_tasks(w, cfg.tasks, cfg.seed, 0.1))]
        nav = summarize(outcomes)
        row.update({"nav_tasks": nav["tasks"], "nav_success": nav["success_rate"],
                    "nav_length_ratio": nav["length_ratio"], "nav_collisions": nav["collisions"]})
    else:
        row.update({"nav_tasks": 0, "nav_success": None, "nav_length_ratio": None, "nav_collisions": None})
    row["seconds"] = time.perf_counter() - t0
    return {k: _plain(row.get(k)) for k in COLUMNS}


def _plain(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


# ----------------------------------------------------------------- many worlds
def run_bench(worlds, cfg: BenchConfig, jobs: int = 1, scheduler: str | None = None, blind_row: bool = False,
              progress=None) -> dict:
    """Every world's row, and the summary. jobs > 1: joblib processes; scheduler: the address of a
    Dask scheduler (tcp://host:port), or a dask.distributed Client. blind_row: every world also
    runs with the blind camera (the control: what the images add). {"rows": [...], "summary": {...}}."""
    cfg.validate()
    specs = expand_worlds(worlds)
    jobs_list = [(s, cfg) for s in specs]
    if blind_row:
        if cfg.camera == "blind":
            raise ValueError("--blind-row with --camera blind: the rows are blind already")
        blind = dataclasses.replace(cfg, camera="blind")
        jobs_list += [(s, blind) for s in specs]
    if not (isinstance(jobs, int) and 1 <= jobs <= 256):
        raise ValueError(f"jobs must be an integer in [1, 256], got {jobs!r}")
    if scheduler is not None:
        rows = _on_dask(jobs_list, scheduler)
    elif jobs > 1:
        from joblib import Parallel, delayed

        rows = Parallel(n_jobs=jobs)(delayed(bench_world)(s, c) for s, c in jobs_list)
    else:
        rows = []
        for s, c in jobs_list:
            rows.append(bench_world(s, c))
            if progress:
                progress(1)
    return {"rows": rows, "summary": summarize_rows(rows), "config": dataclasses.asdict(cfg), "worlds": specs}


def _on_dask(jobs_list, scheduler) -> list[dict]:
    try:
        from dask.distributed import Client
    except ImportError:
        raise ValueError("--scheduler needs dask.distributed: pip install 'topomem[dask]'") from None
    own = not isinstance(scheduler, Client)
    client = Client(scheduler) if own else scheduler
    try:
        futures = client.map(bench_world, [s for s, _ in jobs_list], [c for _, c in jobs_list], pure=False)
        return client.gather(futures)
    finally:
        if own:
            client.close()


def summarize_rows(rows: list[dict]) -> dict:
    """Per camera mode: the mean of every MEANS column over the worlds that have it, and the worst
    world (lowest relocalization share; ties by the most false localization) with its row."""
    out = {}
    for cam in dict.fromkeys(r["camera"] for r in rows):
        rs = [r for r in rows if r["camera"] == cam]
        means = {}
        for k in MEANS:
            vals = [r[k] for r in rs if r[k] is not None]
            means[k] = float(np.mean(vals)) if vals else None
        worst = {}
        for k in MEANS:
            have = [r for r in rs if r[k] is not None]
            if have:
                pick = (max if k in LOWER_BETTER else min)(have, key=lambda r: r[k])
                worst[k] = {"world": pick["world"], "value": pick[k]}
        out[cam] = {"worlds": len(rs), "mean": means, "worst": worst}
    return out


def write_outputs(result: dict, out: str | Path) -> list[Path]:
    """DIR/worlds.csv (one row a world, COLUMNS) and DIR/bench.json (rows, summary, settings)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "worlds.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for r in result["rows"]:
            w.writerow(["" if r[k] is None else r[k] for k in COLUMNS])
    (out / "bench.json").write_text(json.dumps(result, indent=1))
    return [out / "worlds.csv", out / "bench.json"]


__all__ = ["BenchConfig", "COLUMNS", "bench_world", "expand_worlds", "run_bench", "summarize_rows", "write_outputs"]
