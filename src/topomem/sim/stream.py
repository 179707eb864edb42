"""Turn a pose sequence in a world into sensor frames (camera, laser, odometry, label)."""

from __future__ import annotations

from typing import Iterator, Sequence

import numpy as np

from topomem.model.frame import Frame, action_at
from topomem.sim.sensors import Camera, Laser, Odometry, frame_rng
from topomem.sim.world import World


def simulate(world: World, times: np.ndarray, poses: np.ndarray, labels: Sequence[str | None] | None = None,
             camera: Camera | None = Camera(), laser: Laser | None = Laser(), odometry: Odometry = Odometry(),
             condition: str = "cloudy", seed: int = 0, frame_poses: np.ndarray | None = None) -> Iterator[Frame]:
    """Frames along true poses (in the world's frame). Labels default to the room under each pose;
    noise is per frame, seeded by (seed, frame index), so any slice of a run renders the same as the
    whole run. `frame_poses` reports the poses in another frame (COLD's lab frame) instead."""
    times = np.asarray(times, float)
    world_poses = np.asarray(poses, float)
    poses = world_poses if frame_poses is None else np.asarray(frame_poses, float)
    odo = odometry.run(poses, np.random.Generator(np.random.PCG64([seed, 7])))
    for i in range(len(poses)):
        pose = poses[i]
        render = world_poses[i]
        turn, speed = action_at(times, poses, i)
        label = labels[i] if labels is not None else world.label_at(render[:2])
        yield Frame(
            index=i, time=float(times[i]), pose=pose.copy(), odometry=odo[i].copy(), turn_rad=turn, speed_mps=speed,
            image=camera.render(world, render, condition, frame_rng(seed, i, "camera"), time_s=float(times[i]), run=seed)
            if camera else None,
            laser=laser.scan(world, render, frame_rng(seed, i, "laser")) if laser else None,
            label=label,
        )
