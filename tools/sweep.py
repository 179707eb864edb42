"""Parameter sweeps on the shared COLD runs, the protocol of `topomem map` without the files.

Run: python tools/sweep.py SEQ[,SEQ...] 'JSON list of parameter dicts'
e.g. python tools/sweep.py freiburg/seq1_cloudy1 '[{}, {"position_scale_m": 0.2}]'
Each dict is merged onto MemoryParams() as a --config file would be. Sensors and features are
computed once per sequence and shared by all settings.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from topomem import Memory, MemoryParams
from topomem.io.datasets import open_source
from topomem.eval.metrics import Featurizer, inference_pass, learn_pass

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cold"


class Recorded:
    def __init__(self, records):
        self.records, self.n_frames = records, len(records)

    def frames(self):
        return iter(self.records)


def main() -> None:
    seqs, settings = sys.argv[1].split(","), json.loads(sys.argv[2])
    fz = Featurizer()
    for seq in seqs:
        src = Recorded(learn_pass(Memory(MemoryParams(replay="off")), open_source(str(DATA / seq)), fz).records)
        for kw in settings:
            mem = Memory(MemoryParams.from_dict(kw))
            t0 = time.perf_counter()
            learned = learn_pass(mem, src, fz)
            ms = 1e3 * (time.perf_counter() - t0) / src.n_frames
            m, _ = inference_pass(mem, src, learned, fz)
            e, s = m["epmn"], m["smn"]
            print(f"{seq} {json.dumps(kw)}: EPMN {e['nodes']} nodes ({e['nodes'] / src.n_frames:.2f}/frame), "
                  f"{100 * e['accuracy_0.1m']:.1f} % at 0.1 m; SMN {s['nodes']} nodes, "
                  f"{100 * s['label_accuracy']:.1f} % labels; {ms:.2f} ms/frame (both layers)", flush=True)


if __name__ == "__main__":
    main()
