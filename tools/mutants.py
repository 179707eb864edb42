"""Plant known bugs in a copy of topomem and report which the test suite catches.

Run: python tools/mutants.py [--tests "tests/test_equations.py tests/test_planted.py ..."] [--old] [--only TEXT]

Each mutant is one textual change to one source file, applied to a copy of src/ in a temporary
folder; the tests then run against that copy (PYTHONPATH puts it before the installed package, and
the script checks that the copy is what the tests imported). A mutant is caught when the tests
fail. The unmutated copy runs first and must pass. `--old` restricts the run to the test files
that existed before issue 8, to show what the new tests add.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# name: (file under src/topomem, old text, new text)
MUTANTS = {
    "prune threshold at mean only": (
        "model/irkm.py", "threshold = r.mean() + r.std()", "threshold = r.mean()"),
    "prune threshold at mean + 2 std": (
        "model/irkm.py", "threshold = r.mean() + r.std()", "threshold = r.mean() + 2 * r.std()"),
    "pruning never called": (
        "memory.py", "                self._replay_some(None)\n            self.prune()\n", "                self._replay_some(None)\n"),
    "Gamma context not adapted": (
        "model/reference.py", "rows += rates[:, None] * (np.concatenate((x, context)) - rows)",
        "rows[:, : self.dim] += rates[:, None] * (x - rows[:, : self.dim])"),
    "beta and 1 - beta swapped": (
        "model/irkm.py", "return beta * self.state_[b, : self.context_dims] + (1.0 - beta) * self.state_[b, self.dim :]",
        "return (1.0 - beta) * self.state_[b, : self.context_dims] + beta * self.state_[b, self.dim :]"),
    "SMN fed the input, not the EPMN winner's weight": (
        "memory.py", "sres = sm.step_checked(ep.state_[res.winner, : ep.dim], z)", "sres = sm.step_checked(ep.encode(f, p), z)"),
    "SMN fed the input, not the EPMN winner's weight (compiled frame)": (
        "engine/frame.py", "learn_step(state[ew, :dim], label", "learn_step(x, label"),
    "turn sign of recorded actions flipped": (
        "engine/rows.py", "inc[5] = math.sin(turn)", "inc[5] = -math.sin(turn)"),
    "insertion allowed at activity == rho_a": (
        "engine/learn.py", "activity < pf[P_RHO_A]", "activity <= pf[P_RHO_A]"),
    "one-frame glitches never judged": (
        "model/irkm.py", "self.pending_[new] = -2 if back and new not in (best, second) else -1", "self.pending_[new] = -1"),
    # --- the parts around the model (issue 28): at least three in each, caught by tests/test_parts_*.py
    # tracker (localize.py)
    "tracker: sideways increment's sign flipped": (
        "slam/localize.py", "dy + s_t * noise[:, 1]", "-dy + s_t * noise[:, 1]"),
    "tracker: estimate's heading from atan2(cos, sin)": (
        "slam/localize.py", "heading = math.atan2(float(wi @ np.sin(src[:, 2])), float(wi @ np.cos(src[:, 2])))",
        "heading = math.atan2(float(wi @ np.cos(src[:, 2])), float(wi @ np.sin(src[:, 2])))"),
    "tracker: a place's view agreement sign flipped": (
        "slam/localize.py", "facing = u @ hv.T - cand.strength[None, :]", "facing = -(u @ hv.T) - cand.strength[None, :]"),
    "tracker: corrections never counted (never settles)": (
        "slam/localize.py", "            self.frames_ += 1\n", "            pass\n"),
    # planner (nav/planner.py)
    "planner: driven links looked up in drive order": (
        "nav/planner.py", "driven.setdefault((min(a, b), max(a, b)), [])", "driven.setdefault((a, b), [])"),
    "planner: a reversed drive keeps its turn": (
        "nav/planner.py", '"turn_rad": wrap_angle(-t)}', '"turn_rad": wrap_angle(t)}'),
    "planner: drives both ways summed, not averaged": (
        "nav/planner.py", "length = float(np.mean(d))", "length = float(np.sum(d))"),
    "planner: undriven edges cost no penalty": (
        "nav/planner.py", "cost=s * undriven_penalty)", "cost=s)"),
    # map odometry and scan matching (scanmatch.py, memory.py _dead_reckon)
    "scan matching: new keyframe at the wheels' pose": (
        "slam/scanmatch.py", "self._keyframe(scan, self.pose_)", "self._keyframe(scan, self._last_odo)"),
    "scan matching: keyframe moves on while it is near": (
        "slam/scanmatch.py", "if math.hypot(inc[0], inc[1]) > self.keyframe_m or", "if math.hypot(inc[0], inc[1]) < self.keyframe_m or"),
    "dead reckoning: increment taken backwards": (
        "slam/mapodometry.py", "inc = relative_pose(last, odo)", "inc = relative_pose(odo, last)"),
    "dead reckoning: increment added in the map frame": (
        "slam/mapodometry.py", "self.pose_ = compose(self.pose_, inc)", "self.pose_ = self.pose_ + inc"),
    "dead reckoning: distance since a match not counted": (
        "slam/mapodometry.py", "            self.since_match_m_ += math.hypot(inc[0], inc[1])\n", ""),
    # loop closure and the pose graph (slam/posegraph.py, slam/loops.py)
    "pose graph: link noise does not grow with the distance": (
        "slam/posegraph.py", "s_xy = pr.link_sigma_m + pr.link_sigma_per_m * distance", "s_xy = pr.link_sigma_m + pr.link_sigma_per_m"),
    "pose graph: forgetting anchors the removed places": (
        "slam/posegraph.py", "for i in sorted(lost - gone):", "for i in sorted(lost & gone):"),
    "pose graph: residual composes the motion first": (
        "slam/posegraph.py", "p = compose(pose_a, rel)", "p = compose(rel, pose_a)"),
    "loop closure: an old place seen again never vouched for": (
        "slam/loops.py", "if not (inserted or ep.born_[winner] > n_frames - lp.young_frames or seen):",
        "if not (inserted or ep.born_[winner] > n_frames - lp.young_frames):"),
    "loop closure: link factor driven backwards": (
        "slam/loops.py", "drive = relative_pose(lodo, odo)", "drive = relative_pose(odo, lodo)"),
    # forgetting (model/forgetting.py)
    "forgetting: a win never clears the misses": (
        "model/forgetting.py", "        ep.misses_[winner] = 0\n", ""),
    "forgetting: removed one miss early": (
        "model/forgetting.py", "if ep.misses_[old] >= fp.misses and old not in doomed:", "if ep.misses_[old] >= fp.misses - 1 and old not in doomed:"),
    "forgetting: a passage won is not reset for the next": (
        "model/forgetting.py", "self.expected_, self.expected_won_ = jid, False", "self.expected_ = jid"),
    "forgetting: removed places stay in the blocked links": (
        "model/forgetting.py", "        self.blocked_ = {p for p in self.blocked_ if place_id not in p}\n", ""),
    # replay queue (model/replay.py ReplayQueue: queue_batch, owe, take, get_state; engine/schedule.py)
    "replay queue: quota spread over one frame fewer": (
        "engine/schedule.py", "left = batch_size - done + 1", "left = batch_size - done"),
    "replay queue: sequences marked at their ends": (
        "model/replay.py", "first[np.cumsum(n_seq) - n_seq] = True", "first[np.cumsum(n_seq) - 1] = True"),
    "replay queue: a budget below a sequence feeds none": (
        "model/replay.py", "if budget is not None and fed > 0 and fed + (q - pos) > budget:",
        "if budget is not None and fed >= 0 and fed + (q - pos) > budget:"),
    "replay queue: drawn sequences at the recent depth": (
        "model/replay.py", "layer.replay_sequences(drawn, drawn_depth, flat, lengths)",
        "layer.replay_sequences(drawn, depth, flat, lengths)"),
    "replay queue: which layers a sequence feeds inverted": (
        "model/replay.py", "through = np.repeat(~np.array(alone, dtype=np.bool_), n_seq)",
        "through = np.repeat(np.array(alone, dtype=np.bool_), n_seq)"),
    "replay queue: what is still owed dropped when a batch is owed": (
        "model/replay.py", "            self._ids = np.concatenate((self._ids[h:], ids))\n",
        "            self._ids = ids\n            h = self._ids.size\n"),
    "replay queue: the head not saved with the rest (get_state from index 0)": (
        "model/replay.py", "        h = self._head\n        arrays = {", "        h = 0\n        arrays = {"),
    # store (store.py)
    "store: distance since a match saved, not loaded": (
        "slam/mapodometry.py", '        self.since_match_m_ = float(mp["since_match_m"])\n', ""),
    "store: map pose loaded as float32": (
        "slam/mapodometry.py", 'self.pose_ = _floats(mp["pose"], 3, "the mapping pose")',
        'self.pose_ = _floats(mp["pose"], 3, "the mapping pose").astype(np.float32)'),
    "store: localizer and pose graph arrays not checked": (
        "io/store.py", '            check_localizer(split["localizer"], params.localizer.n_particles)\n', "            pass\n"),
    "store: whether the expected place won, not loaded": (
        "model/forgetting.py", '        self.expected_won_ = bool(fg["expected_won"])\n', ""),
    "store: the place the pose was pinned to, not loaded": (
        "slam/mapodometry.py", '        self.pinned_ = int(mp.get("pinned", -1))\n', ""),
    # issue 29 (the fourth element: the test files that guard the part; run alone for speed)
    "lifelong state not in the map's commit": (
        "eval/lifelong.py", 'save_memory(self.memory_, out / "map.db", extra={RUN_KEY: state})',
        'save_memory(self.memory_, out / "map.db")', ["tests/test_lifelong_commit.py"]),
    "folder lock shared, not exclusive": (
        "io/folderlock.py", "fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)", "fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)",
        ["tests/test_lifelong_commit.py"]),
    "resume ignores its options": (
        "cli.py", "            _check_resumed(run.params_dict(), given, _given_options(ctx))\n", "",
        ["tests/test_lifelong_commit.py"]),
    "lifelong.json taken unchecked": (
        "eval/lifelong.py", "copy = _read_state_file(f) if f.is_file() else None",
        "copy = json.loads(f.read_text()) if f.is_file() else None", ["tests/test_lifelong_commit.py"]),
    "lap row written before the commit": (
        "eval/lifelong.py", "                self.save(out)\n                self._append_lap_row(out)\n",
        "                self._append_lap_row(out)\n                self.save(out)\n", ["tests/test_diskfull.py"]),
    "episodic/motion not checked": (
        "io/mapcheck.py", "if not (math.isfinite(motion[0]) and motion[0] >= 0 and blocks_ok", "if not (True",
        ["tests/test_mapvalues.py"]),
    "localizer 'lost' taken as truthy": (
        "io/mapcheck.py", 'if not isinstance(lm["lost"], bool):', "if False:", ["tests/test_mapvalues.py"]),
    "mapping pose unchecked": (
        "io/mapcheck.py", 'if not _pose(mp["pose"]):', "if False:", ["tests/test_mapvalues.py"]),
    "pose graph history iterations unchecked": (
        "io/mapcheck.py", "if np.any((it != 1) & (it != params.localizer.closure_iterations)):", "if False:",
        ["tests/test_mapvalues.py"]),
    "integer parameters unbounded above": (
        "params.py", "            if v > top:", "            if False:", ["tests/test_mapvalues.py"]),
    "YAML aliases allowed": (
        "io/untrusted.py", "if self.check_event(yaml.AliasEvent):", "if False:", ["tests/test_untrusted.py"]),
    "keys of any type allowed": (
        "io/untrusted.py", "if not isinstance(k, str):", "if False:", ["tests/test_untrusted.py"]),
    "untrusted values echoed": (
        "io/untrusted.py", "return repr(v) if len(v) <= SHOWN_CHARS else", "return repr(v) if True else",
        ["tests/test_untrusted.py"]),
    "map's sqlite errors not caught": (
        "cli.py", "except sqlite3.Error as e:  # (a full disk", "except ZeroDivisionError as e:  # (a full disk",
        ["tests/test_diskfull.py"]),
    "position off the map accepted": (
        "nav/planner.py", "if off is not None and off > max_offset_m:", "if False:", ["tests/test_nav_offsets.py"]),
    "nan,1 taken as a label": (
        "nav/planner.py", "if len(parts) == 2 and all(_is_float(q) for q in parts):", "if False:",
        ["tests/test_nav_offsets.py"]),
    "labels unbounded": (
        "memory.py", "if label is not None and len(self.labels_) >= self.params.max_labels:", "if False:",
        ["tests/test_threads_labels.py"]),
    "map signature not verified": (
        "io/store.py", "if signing_key is not None and not verify(signature, checksum, signing_key):", "if False:",
        ["tests/test_signing.py"]),
    "save not under the memory's lock": (
        "memory.py", "    @serialized\n    def save(self", "    def save(self", ["tests/test_threads_labels.py"]),
}

# the fast test files (no shared data needed); test_cli's data tests add minutes and catch nothing more
NEW_TESTS = [
    # the parts around the model, each on its own (issue 28): fast, and first, so that a part's mutant stops early
    "tests/test_parts_tracker.py", "tests/test_parts_planner.py", "tests/test_parts_odometry.py",
    "tests/test_parts_posegraph.py", "tests/test_parts_forget.py", "tests/test_parts_replay.py",
    "tests/test_parts_store.py",
    "tests/test_equations.py", "tests/test_planted.py", "tests/test_memory.py", "tests/test_contract.py",
    "tests/test_pruning.py", "tests/test_inputs.py", "tests/test_store.py"]
OLD_TESTS = ["tests/test_equations.py", "tests/test_memory.py"]  # the model's tests before issue 8


def plant(tmp: Path, name: str | None) -> Path:
    """The copy of src/ with mutant `name` (None: none) planted; returns the numba cache folder
    its tests use. The copy keeps the files' times (copy2), so numba's cache of an unchanged file
    stays valid from one mutant to the next and only the mutated file's kernels compile again.
    A mutated file whose functions other files' kernels compile inline (numba's cache checks only
    a kernel's own file) gets a cache of its own, empty."""
    src = tmp / "src"
    if src.exists():
        shutil.rmtree(src)
    shutil.copytree(ROOT / "src", src, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    shared = tmp / "numba-cache"
    if name is None:
        return shared
    fname, old, new = MUTANTS[name][:3]
    f = src / "topomem" / fname
    text = f.read_text()
    if text.count(old) != 1:
        raise SystemExit(f"mutant {name!r}: the text to replace occurs {text.count(old)} times in {fname}; update this script")
    f.write_text(text.replace(old, new))
    if not _inlined_elsewhere(src / "topomem", f):
        return shared
    own = tmp / "numba-own"
    if own.exists():
        shutil.rmtree(own)
    return own


def _inlined_elsewhere(package: Path, f: Path) -> bool:
    """Whether another module's compiled kernels may hold code of `f` (they import from it)."""
    if "jit" not in f.read_text():
        return False
    stem = f.stem
    for g in package.rglob("*.py"):
        if g != f:
            t = g.read_text()
            if "jit" in t and (f"from .{stem} import" in t or f"from ..{stem} import" in t or f"import {stem}" in t):
                return True
    return False


def run_tests(tmp: Path, tests: list[str], cache: Path | None = None) -> tuple[int, str, float]:
    env = dict(os.environ, PYTHONPATH=str(tmp / "src"), PYTHONDONTWRITEBYTECODE="1")
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = str(cache)
    env.pop("CI", None)
    check = subprocess.run([sys.executable, "-c", "import topomem; print(topomem.__file__)"], env=env,
                           capture_output=True, text=True, cwd=ROOT)
    if not check.stdout.strip().startswith(str(tmp)):
        raise SystemExit(f"the tests would import topomem from {check.stdout.strip()}, not the mutated copy")
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests], env=env,
                       capture_output=True, text=True, cwd=ROOT)
    failed = [ln.split(" ")[1] for ln in r.stdout.splitlines() if ln.startswith("FAILED ")]
    return r.returncode, (failed[0] if failed else ""), time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tests", help="test files to run (default: the fast suite)")
    ap.add_argument("--old", action="store_true", help="only the tests that existed before issue 8")
    ap.add_argument("--only", help="only the mutants whose name contains this text (e.g. 'planner:')")
    ap.add_argument("--own", action="store_true", help="only the mutants that name their own test files")
    args = ap.parse_args()
    tests = args.tests.split() if args.tests else (OLD_TESTS if args.old else NEW_TESTS)
    tests = [t for t in tests if (ROOT / t).exists()]
    own = {name: m[3] for name, m in MUTANTS.items() if len(m) > 3}
    names = [n for n in MUTANTS if (args.only is None or args.only in n) and (not args.own or n in own)]
    with tempfile.TemporaryDirectory(prefix="topomem-mutants-") as d:
        tmp = Path(d)
        cache = plant(tmp, None)
        every = tests + sorted({t for n in names for t in own.get(n, []) if t not in tests})
        code, _, secs = run_tests(tmp, every, cache)
        if code != 0:
            print(f"the unmutated copy fails the tests (exit {code}): fix the suite first")
            return 2
        print(f"tests: {' '.join(every)} (unmutated: pass, {secs:.0f} s)", flush=True)
        caught = 0
        for name in names:
            cache = plant(tmp, name)
            code, first, secs = run_tests(tmp, own.get(name, tests), cache)
            ok = code == 1
            caught += ok
            verdict = f"caught by {first}" if ok else ("SURVIVED" if code == 0 else f"error (exit {code})")
            print(f"  {name:<50} {verdict} ({secs:.0f} s)", flush=True)
        print(f"{caught} of {len(names)} mutants caught")
    return 0 if caught == len(names) else 1


if __name__ == "__main__":
    sys.exit(main())
