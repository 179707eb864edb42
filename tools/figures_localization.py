"""The localization figures of docs/localization.md and the README.

    python tools/figures_localization.py

docs/figures/localization_freiburg_seq1.png: Freiburg seq1 (sensor seed 1) localized against its map
from odometry noise 1: estimate, raw odometry and truth over the map.
docs/figures/loop_closure_office.png: the built-in office, two laps mapped from odometry noise 1:
the wheels alone, the wheels with loop closure, and scan odometry with loop closure (the default);
places coloured by their error against ground truth.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from topomem import Memory, MemoryParams
from topomem.io.datasets import open_source
from topomem.eval.metrics import Featurizer, inference_pass, learn_pass, node_truth
from topomem.eval.plots import figure_localization, figure_loop_closure

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cold"
OUT = Path(__file__).resolve().parents[1] / "docs" / "figures"


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    seq = str(DATA / "freiburg" / "seq1_cloudy1")
    mem = Memory(MemoryParams(), seed=0)
    fz = Featurizer(seed=0)
    learn_pass(mem, open_source(seq, seed=0), fz)
    src = open_source(seq, seed=1, odometry_noise=1)
    _, rows = inference_pass(mem, src, None, fz, use_odometry=True)
    figure_localization(mem, rows, src.world, OUT / "localization_freiburg_seq1.png",
                        title="Freiburg seq1 on its map, odometry noise 1", to_world=src.to_world)
    office = open_source("sim:office:laps=2", seed=0, odometry_noise=1)
    maps = []
    for name, scan, closure in (("wheels alone", False, False), ("wheels, loop closure", False, True),
                                ("scan odometry, loop closure (default)", True, True)):
        p = MemoryParams()
        p = dataclasses.replace(p, localizer=dataclasses.replace(p.localizer, loop_closure=closure, scan_odometry=scan))
        m = Memory(p, seed=0)
        learned = learn_pass(m, office, fz, use_odometry=True)
        maps.append((name, m, node_truth(learned)))
    figure_loop_closure(maps, office.world, OUT / "loop_closure_office.png",
                        title="sim:office, 2 laps from odometry noise 1")
    print("wrote", OUT / "localization_freiburg_seq1.png", OUT / "loop_closure_office.png")


if __name__ == "__main__":
    main()
