"""A simulated robot, closed loop: it holds its pose and takes one velocity command at a time.

`Robot.step(v, w, dt)` moves the robot (one unicycle step, `geometry.unicycle_step`), refuses a
move that would bring its body into an occupied cell (the robot stops there and only turns; the
contact is counted) and returns the frame its sensors see at the new pose, as RatInABox's
`Agent.update` lets an outside policy steer its agent. The frames are those `sim.stream.simulate`
renders along the same poses: the same camera, laser, labels and per-frame seeds
(`sensors.frame_rng`); the wheel odometry is integrated step by step with noise drawn per frame
(`odometry_step`), since a closed loop cannot know the whole run in advance.

The world may change while the robot runs (`World.block`): every step reads the world as it is.
"""

from __future__ import annotations

import math

import numpy as np

from topomem.model.frame import Frame
from topomem.slam.geometry import compose, unicycle_step, wrap_angle
from topomem.sim.sensors import Camera, Laser, Odometry, frame_rng
from topomem.sim.world import World

DEFAULT_RADIUS_M = 0.1


def odometry_step(model: Odometry, odo: np.ndarray, a: np.ndarray, b: np.ndarray,
                  rng: np.random.Generator) -> np.ndarray:
    """The odometry pose after the true move a -> b, with `model`'s noise (the same model as
    `Odometry.run`: translation noise relative to the move, rotation noise relative to the turn,
    plus a drift per metre), drawn from `rng`."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    fwd, side = c * dx + s * dy, -s * dx + c * dy
    dth = float(wrap_angle(float(b[2] - a[2])))
    n = rng.standard_normal(4)
    fwd_n = fwd * (1 + model.trans_noise * n[0])
    side_n = side * (1 + model.trans_noise * n[1])
    dth_n = dth * (1 + model.rot_noise * n[2]) + model.drift_rad_per_m * math.hypot(fwd, side) * (1.0 + 0.5 * n[3])
    # as Odometry.run: the move along the odometry's current heading, then the turn
    return compose(odo, (fwd_n, side_n, dth_n))


class Robot:
    """A differential-drive robot in `world`.

    Parameters: world, start pose (x, y, heading; the world's frame), camera and laser (None: no
    such sensor), odometry (its noise model), condition (the camera's light), seed (the sensors'
    noise), radius_m (the body: a move ending closer than this to an occupied cell is a
    collision), substeps (Euler steps per command).

    State: pose_ (true pose; ground truth, for the simulator and the scoring only), odometry_ (the
    wheel odometry pose, which starts at the true start pose), index_ (frames so far), time_ (s),
    collisions_ (refused moves), distance_m_ (true distance driven)."""

    def __init__(self, world: World, pose, camera: Camera | None = Camera(), laser: Laser | None = Laser(),
                 odometry: Odometry = Odometry(), condition: str = "cloudy", seed: int = 0,
                 radius_m: float = DEFAULT_RADIUS_M, substeps: int = 1):
        q = np.asarray(pose, dtype=np.float64)
        if q.shape != (3,) or not np.all(np.isfinite(q)):
            raise ValueError(f"a robot's pose is three finite numbers (x, y, heading), got {pose!r}")
        if not (math.isfinite(radius_m) and radius_m >= 0):
            raise ValueError(f"radius_m must be a finite number >= 0, got {radius_m!r}")
        if not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        self.world = world
        self.camera = camera
        self.laser = laser
        self.odometry = odometry
        self.condition = condition
        self.seed = int(seed)
        self.radius_m = float(radius_m)
        self.substeps = substeps
        self.pose_ = q.copy()  # kept as given; every move wraps the heading
        self.odometry_ = self.pose_.copy()
        self.index_ = 0
        self.time_ = 0.0
        self.collisions_ = 0
        self.distance_m_ = 0.0
        self._noisy = odometry.trans_noise > 0 or odometry.rot_noise > 0 or odometry.drift_rad_per_m > 0
        self._last = (0.0, 0.0)  # the last step's (turn, speed)

    # ---------------------------------------------------------------- motion
    def collides(self, pose) -> bool:
        """Whether the body at `pose` overlaps an occupied cell (or leaves the grid)."""
        return bool(self.world.clearance_at(np.asarray(pose, float)[:2]) < max(self.radius_m, 1e-9))

    def _path_collides(self, a: np.ndarray, b: np.ndarray) -> bool:
        """The segment a -> b sampled every radius (at least its end): a short move cannot jump a
        wall between two samples."""
        d = float(np.hypot(b[0] - a[0], b[1] - a[1]))
        n = max(1, int(math.ceil(d / max(self.radius_m, 0.01))))
        t = np.arange(1, n + 1)[:, None] / n
        pts = a[None, :2] + t * (b[:2] - a[:2])[None, :]
        return bool(np.any(self.world.clearance_at(pts) < max(self.radius_m, 1e-9)))

    def move(self, v: float, w: float, dt: float) -> bool:
        """Drive at v m/s turning at w rad/s for dt s. A move into an obstacle is refused: the
        robot turns on the spot instead, and the contact counts. Returns whether it collided.
        Moves the true pose only (no frame, no odometry): `step` is the sensing form."""
        for name, val in (("v", v), ("w", w), ("dt", dt)):
            if not math.isfinite(val):
                raise ValueError(f"{name} must be finite, got {val!r}")
        if dt <= 0:
            raise ValueError(f"dt must be > 0 s, got {dt}")
        new = unicycle_step(self.pose_, v, w, dt, self.substeps)
        collided = v != 0 and self._path_collides(self.pose_, new)
        if collided:
            self.collisions_ += 1
            new = unicycle_step(self.pose_, 0.0, w, dt)
        dist = float(np.hypot(new[0] - self.pose_[0], new[1] - self.pose_[1]))
        self._last = (float(wrap_angle(float(new[2] - self.pose_[2]))), dist / dt)
        self._advance_odometry(self.pose_, new)
        self.distance_m_ += dist
        self.pose_ = new
        self.index_ += 1
        self.time_ += dt
        return collided

    def _advance_odometry(self, a: np.ndarray, b: np.ndarray) -> None:
        if not self._noisy:
            self.odometry_ = b.copy()
            return
        rng = frame_rng(self.seed, self.index_ + 1, "odometry")
        self.odometry_ = odometry_step(self.odometry, self.odometry_, a, b, rng)

    # ---------------------------------------------------------------- sensing
    def frame(self) -> Frame:
        """What the sensors see now (frame index_, at time_)."""
        i, pose = self.index_, self.pose_
        turn, speed = self._last if i else (0.0, 0.0)
        return Frame(
            index=i, time=float(self.time_), pose=pose.copy(), odometry=self.odometry_.copy(), turn_rad=turn,
            speed_mps=speed,
            image=self.camera.render(self.world, pose, self.condition, frame_rng(self.seed, i, "camera"),
                                     time_s=float(self.time_), run=self.seed)
            if self.camera else None,
            laser=self.laser.scan(self.world, pose, frame_rng(self.seed, i, "laser")) if self.laser else None,
            label=self.world.label_at(pose[:2]),
        )

    def step(self, v: float, w: float, dt: float) -> Frame:
        """One command, then the frame at the new pose."""
        self.move(v, w, dt)
        return self.frame()
