"""The paper-protocol table of docs/vision.md from `topomem map` runs.

    for seed in 1000 1001 1002 1003; do for cam in easy hard blind; do
        topomem map sim:building:seed=$seed --camera $cam --out runs/b$seed-$cam; done; done
    python tools/vision_table.py runs/b*-*/metrics.json

Prints a Markdown row per run (world, camera, frames, places, EPMN within 0.1 m, SMN labels).
"""

from __future__ import annotations

import json
import sys


def main() -> None:
    rows = []
    for f in sys.argv[1:]:
        m = json.load(open(f))
        rows.append((m["source"], ("easy", "hard", "blind").index(m.get("camera", "easy")), m))
    print("| world | camera | frames | EPMN places | EPMN within 0.1 m | SMN labels |")
    print("|---|---|---|---|---|---|")
    for src, _, m in sorted(rows, key=lambda r: (r[0], r[1])):
        lab = m["smn"]["label_accuracy"]
        print(f"| `{src}` | {m.get('camera', 'easy')} | {m['frames']} | {m['epmn']['nodes']} | "
              f"{100 * m['epmn']['accuracy_0.1m']:.1f} % | {'n/a' if lab is None else f'{100 * lab:.1f} %'} |")


if __name__ == "__main__":
    main()
