"""What an image descriptor costs per frame: the random CNN, HOG and the GIST-like descriptor on
hard-camera images of the sim:office tour, in batches of 32 (as the learning pass computes them)
and one at a time (as a navigating robot does). Best of three rounds.

    python tools/features_speed.py [--frames 256]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from topomem.io.features import IMAGE_DESCRIPTORS, image_descriptor
from topomem.sim import Camera, build_office, tour


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=256)
    args = ap.parse_args()
    w = build_office()
    t, poses = tour(w)
    idx = np.linspace(0, len(poses) - 1, args.frames).astype(int)
    cam = Camera(mode="hard")
    rng = np.random.default_rng(0)
    ims = np.stack([cam.render(w, poses[i], rng=rng, time_s=float(t[i])) for i in idx])
    print("| descriptor | ms per frame, batches of 32 | ms per frame, one at a time |")
    print("|---|---|---|")
    for name in IMAGE_DESCRIPTORS:
        d = image_descriptor(name)
        d(ims[:4])
        batch, single = [], []
        for _ in range(3):
            t0 = time.perf_counter()
            for a in range(0, len(ims), 32):
                d(ims[a:a + 32])
            batch.append((time.perf_counter() - t0) / len(ims))
            t0 = time.perf_counter()
            for im in ims[:64]:
                d(im)
            single.append((time.perf_counter() - t0) / 64)
        print(f"| {name} | {1e3 * min(batch):.2f} | {1e3 * min(single):.2f} |")


if __name__ == "__main__":
    main()
