"""How much of the camera's appearance two runs of one COLD lab share.

    python benchmarks/camera_cross_run.py [--lab /work/shared/data/cold/freiburg] [--runs seq1_cloudy1 seq2_cloudy1]

For every 25th pose of the first run (in the lab's places.lst frame), the pose is put into each
run's map through its align.json and the wall texture of every image column is computed in both
runs' maps; printed: the share of columns whose texture is the same, with the textures keyed to
each map's own grid frame and keyed to the lab's frame (World.anchor, what the camera does).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from topomem.sim import Camera
from topomem.sim.motion import Rigid2D, read_places_lst
from topomem.sim.world import load_ros_map


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--lab", type=Path, default=Path("/work/shared/data/cold/freiburg"))
    ap.add_argument("--runs", nargs=2, default=["seq1_cloudy1", "seq2_cloudy1"])
    ap.add_argument("--mode", default="easy")
    a = ap.parse_args()
    runs = []
    for s in a.runs:
        w = load_ros_map(a.lab / s / "map/map.yaml", a.lab / s / "map/labels.json")
        runs.append((w, Rigid2D.from_align_json(a.lab / s / "align.json")))
    _, raw, _, _ = read_places_lst(a.lab / a.runs[0] / "places.lst")
    cam = Camera(mode=a.mode)
    for anchored in (False, True):
        for w, al in runs:
            w.anchor = al.inverse() if anchored else None
        same = []
        for i in range(0, len(raw), 25):
            tex = []
            for w, al in runs:
                rgb, poster, has = cam.wall_texture(cam.wall_hits(w, al.poses(raw[i : i + 1])[0]))
                tex.append(np.where(has[:, None], poster, rgb))
            same.append(np.mean(np.abs(tex[0] - tex[1]).max(axis=1) < 1e-9))
        print(f"{'lab frame (anchor)' if anchored else 'each map its own frame':24s} "
              f"{100 * np.mean(same):.1f} % of columns textured alike")


if __name__ == "__main__":
    main()
