"""Frames per second for render + laser + features on one core, built-in office and a COLD map.

Run: python benchmarks/sensors.py [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from topomem.io.features import RandomCNN
from topomem.sim import Camera, Laser, build_office, tour
from topomem.sim.motion import apply_alignment, read_places_lst
from topomem.sim.sensors import frame_rng
from topomem.sim.world import load_ros_map


def measure(world, poses, n=400):
    cam, las, cnn = Camera(), Laser(), RandomCNN()
    poses = poses[:n]
    t0 = time.perf_counter()
    imgs = [cam.render(world, p, "cloudy", frame_rng(0, i, "camera")) for i, p in enumerate(poses)]
    t1 = time.perf_counter()
    [las.scan(world, p, frame_rng(0, i, "laser")) for i, p in enumerate(poses)]
    t2 = time.perf_counter()
    for k in range(0, len(imgs), 32):
        cnn(np.stack(imgs[k : k + 32]))
    t3 = time.perf_counter()
    n = len(poses)
    return {"render_ms": 1e3 * (t1 - t0) / n, "laser_ms": 1e3 * (t2 - t1) / n, "cnn_ms": 1e3 * (t3 - t2) / n,
            "fps": n / (t3 - t0)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    a = ap.parse_args()
    w = build_office(0)
    _, poses = tour(w)
    print("office", {k: round(v, 2) for k, v in measure(w, poses).items()})
    seq = Path(a.data) / "cold" / "freiburg" / "seq1_cloudy1"
    if seq.is_dir():
        w = load_ros_map(seq / "map" / "map.yaml", seq / "map" / "labels.json")
        _, raw, _, _ = read_places_lst(seq / "places.lst")
        print("cold freiburg seq1", {k: round(v, 2) for k, v in measure(w, apply_alignment(raw, seq / "align.json")).items()})


if __name__ == "__main__":
    main()
