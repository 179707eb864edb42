"""Plant known bugs in a copy of topomem and report which the test suite catches.

Run: python tools/mutants.py [--tests "tests/test_equations.py tests/test_planted.py ..."] [--old]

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
        "irkm.py", "threshold = r.mean() + r.std()", "threshold = r.mean()"),
    "prune threshold at mean + 2 std": (
        "irkm.py", "threshold = r.mean() + r.std()", "threshold = r.mean() + 2 * r.std()"),
    "pruning never called": (
        "memory.py", "            self.replay()\n            self.prune()\n", "            self.replay()\n"),
    "Gamma context not adapted": (
        "irkm.py", "rows += rates[:, None] * (np.concatenate((x, context)) - rows)",
        "rows[:, : self.dim] += rates[:, None] * (x - rows[:, : self.dim])"),
    "beta and 1 - beta swapped": (
        "irkm.py", "return beta * self.state_[b, : self.context_dims] + (1.0 - beta) * self.state_[b, self.dim :]",
        "return (1.0 - beta) * self.state_[b, : self.context_dims] + beta * self.state_[b, self.dim :]"),
    "SMN fed the input, not the EPMN winner's weight": (
        "memory.py", "sres = sm.step_checked(ep.state_[res.winner, : ep.dim], z)", "sres = sm.step_checked(ep.encode(f, p), z)"),
    "turn sign of recorded actions flipped": (
        "episodic.py", "turn = wrap_angle(heading - a[2])", "turn = wrap_angle(a[2] - heading)"),
    "insertion allowed at activity == rho_a": (
        "irkm.py", "and activity < p.rho_a", "and activity <= p.rho_a"),
    "one-frame glitches never judged": (
        "irkm.py", "self.pending_[new] = -2 if back and new not in (best, second) else -1", "self.pending_[new] = -1"),
}

# the fast test files (no shared data needed); test_cli's data tests add minutes and catch nothing more
NEW_TESTS = ["tests/test_equations.py", "tests/test_planted.py", "tests/test_memory.py", "tests/test_contract.py",
             "tests/test_pruning.py", "tests/test_inputs.py", "tests/test_store.py"]
OLD_TESTS = ["tests/test_equations.py", "tests/test_memory.py"]  # the model's tests before issue 8


def plant(tmp: Path, name: str | None) -> None:
    src = tmp / "src"
    if src.exists():
        shutil.rmtree(src)
    shutil.copytree(ROOT / "src", src, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    if name is None:
        return
    fname, old, new = MUTANTS[name]
    f = src / "topomem" / fname
    text = f.read_text()
    if text.count(old) != 1:
        raise SystemExit(f"mutant {name!r}: the text to replace occurs {text.count(old)} times in {fname}; update this script")
    f.write_text(text.replace(old, new))


def run_tests(tmp: Path, tests: list[str]) -> tuple[int, str, float]:
    env = dict(os.environ, PYTHONPATH=str(tmp / "src"), PYTHONDONTWRITEBYTECODE="1")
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
    args = ap.parse_args()
    tests = args.tests.split() if args.tests else (OLD_TESTS if args.old else NEW_TESTS)
    tests = [t for t in tests if (ROOT / t).exists()]
    with tempfile.TemporaryDirectory(prefix="topomem-mutants-") as d:
        tmp = Path(d)
        plant(tmp, None)
        code, _, secs = run_tests(tmp, tests)
        if code != 0:
            print(f"the unmutated copy fails the tests (exit {code}): fix the suite first")
            return 2
        print(f"tests: {' '.join(tests)} (unmutated: pass, {secs:.0f} s)")
        caught = 0
        for name in MUTANTS:
            plant(tmp, name)
            code, first, secs = run_tests(tmp, tests)
            ok = code == 1
            caught += ok
            verdict = f"caught by {first}" if ok else ("SURVIVED" if code == 0 else f"error (exit {code})")
            print(f"  {name:<50} {verdict}")
        print(f"{caught} of {len(MUTANTS)} mutants caught")
    return 0 if caught == len(MUTANTS) else 1


if __name__ == "__main__":
    sys.exit(main())
