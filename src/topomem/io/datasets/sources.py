"""Open a source by name: a COLD sequence folder, a CARMEN log, a ROS bag, or `sim:office`.

    sim:office                 the built-in office, one tour of every room
    sim:office:laps=10:seed=3  options after colons
    sim:building:seed=1000     a procedural building (sim/building.py): seed required; rooms=R
                               (4..60), laps=L, speed=S as for sim:office
    path/to/cold/seq1_cloudy1  a COLD folder (places.lst; std_cam/ images if present, else the
                               map/ and align.json drive the simulated sensors)
    path/to/log.gz             a CARMEN log (FLASER with corrected poses, ODOM as odometry)
    path/to/run.bag, run/      a ROS 1 bag or ROS 2 bag folder (needs the `ros` extra)
"""

from __future__ import annotations

import gzip
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from topomem.model.checks import check_pose_line
from topomem.model.frame import Frame, action_at
from topomem.slam.geometry import wrap_angle
from topomem.sim import Camera, Odometry, build_office, tour
from topomem.sim.building import building_tour
from topomem.sim.motion import Rigid2D, read_places_lst
from topomem.sim.sensors import CAMERA_MODES, blind_image
from topomem.sim.stream import simulate
from topomem.sim.world import World, load_ros_map


@dataclass
class Source:
    """A stream of frames and what is known about it."""

    name: str
    kind: str  # sim, cold, cold-images, carmen, rosbag
    n_frames: int
    frames: Callable[[], Iterator[Frame]]  # a fresh iterator on every call
    world: World | None = None
    info: dict = field(default_factory=dict)
    to_world: Callable[[np.ndarray], np.ndarray] | None = None  # frame poses -> world frame, for figures


def _parse_options(parts: list[str]) -> dict[str, str]:
    out = {}
    for p in parts:
        if "=" not in p:
            raise ValueError(f"bad source option {p!r}: expected key=value, as in sim:office:laps=3")
        k, v = p.split("=", 1)
        out[k.strip()] = v.strip()
    return out


MAX_LAPS = 1000


def _sim_options(opts: dict[str, str], seed: int, what: str = "sim:office") -> tuple[int, int, float]:
    """laps (1..MAX_LAPS), seed (>= 0) and speed (m/s, 0.05..2: the robot must move, and the
    planner's 0.1 m grid at 5 Hz needs at most 2 m/s) of sim:office (or sim:building)."""
    try:
        laps = int(opts.get("laps", 1))
        wseed = int(opts.get("seed", seed))
        speed = float(opts.get("speed", 0.3))
    except ValueError as e:
        raise ValueError(f"bad {what} option: {e} (laps and seed are integers, speed is m/s)") from None
    if not 1 <= laps <= MAX_LAPS:
        raise ValueError(f"{what} laps must be 1..{MAX_LAPS}, got {laps}")
    if wseed < 0:
        raise ValueError(f"{what} seed must be >= 0, got {wseed}")
    if not (math.isfinite(speed) and 0.05 <= speed <= 2.0):
        raise ValueError(f"{what} speed must be 0.05..2 m/s, got {speed}")
    return laps, wseed, speed


def open_building(spec: str, seed: int = 0, allowed=("seed", "rooms", "laps", "speed")):
    """sim:building:seed=N[:rooms=R][:laps=L][:speed=S] -> (World, laps, seed, speed); ValueError
    naming a bad or unknown option."""
    from topomem.sim.building import MAX_ROOMS, MIN_ROOMS, build_building

    parts = spec.split(":")
    if parts[:2] != ["sim", "building"]:
        raise ValueError(f"not a procedural building: {spec!r} (expected sim:building:seed=N)")
    opts = _parse_options(parts[2:])
    unknown = set(opts) - set(allowed)
    if unknown:
        raise ValueError(f"unknown sim:building option(s) {sorted(unknown)}; known: {', '.join(allowed)}")
    if "seed" not in opts:
        raise ValueError("sim:building needs seed=N (N >= 1000 for reported figures, below 1000 for development)")
    laps, wseed, speed = _sim_options(opts, seed, "sim:building")
    try:
        rooms = int(opts["rooms"]) if "rooms" in opts else None
    except ValueError:
        raise ValueError(f"sim:building rooms must be an integer, got {opts['rooms']!r}") from None
    if rooms is not None and not MIN_ROOMS <= rooms <= MAX_ROOMS:
        raise ValueError(f"sim:building rooms must be {MIN_ROOMS}..{MAX_ROOMS}, got {rooms}")
    return build_building(wseed, rooms), laps, wseed, speed


def open_source(spec: str, condition: str = "cloudy", odometry_noise: float = 0.0, seed: int = 0,
                topics: dict[str, str | None] | None = None, camera: str = "easy") -> Source:
    """Open `spec` (see the module doc). `topics` chooses a bag's topics (odom_topic, image_topic,
    scan_topic, label_topic). `camera` is the simulated camera's mode (easy, hard, blind; see
    `sim.Camera`); a source with recorded images takes easy (its images) or blind (one fixed
    image instead). Raises FileNotFoundError or ValueError naming the problem."""
    if camera not in CAMERA_MODES:
        raise ValueError(f"unknown camera {camera!r}: use {', '.join(CAMERA_MODES)}")
    source = _open(spec, condition, odometry_noise, seed, topics, Camera(mode=camera))
    # a bag's info["camera"] names its camera topic (None: no camera); the mode goes beside it
    source.info["camera_mode" if source.kind == "rosbag" else "camera"] = camera
    if camera != "easy" and source.kind not in ("sim", "cold"):
        if camera == "hard":
            raise ValueError(f"--camera hard is the simulated camera; {spec} has recorded sensors (use easy or blind)")
        source.frames = _blinded(source.frames)
    return source


def _blinded(frames: Callable[[], Iterator[Frame]]) -> Callable[[], Iterator[Frame]]:
    """A recorded source's frames with the blind camera's one image in place of each image."""
    import dataclasses

    def gen():
        for fr in frames():
            img = None if fr.image is None else blind_image(*fr.image.shape[:2])
            yield dataclasses.replace(fr, image=img)

    return gen


def _open(spec: str, condition: str, odometry_noise: float, seed: int, topics, cam: Camera) -> Source:
    odometry = Odometry.level(odometry_noise) if odometry_noise else Odometry()
    if spec.startswith("sim:building"):
        world, laps, wseed, speed = open_building(spec, seed)
        times, poses = building_tour(world, laps=laps, seed=wseed, speed_mps=speed)
        return Source(spec, "sim", len(poses),
                      lambda: simulate(world, times, poses, None, camera=cam, odometry=odometry, condition=condition,
                                       seed=seed),
                      world, {"condition": condition, "rooms": sum(r.label != "corridor" for r in world.rooms)})
    if spec.startswith("sim:"):
        parts = spec.split(":")
        if parts[1] != "office":
            raise ValueError(f"unknown simulated world {parts[1]!r}: the simulated ones are sim:office and "
                             f"sim:building:seed=N")
        opts = _parse_options(parts[2:])
        unknown = set(opts) - {"laps", "seed", "speed"}
        if unknown:
            raise ValueError(f"unknown sim:office option(s) {sorted(unknown)}; known: laps, seed, speed")
        laps, wseed, speed = _sim_options(opts, seed)
        world = build_office(wseed)
        times, poses = tour(world, laps=laps, seed=wseed, speed_mps=speed)
        return Source(spec, "sim", len(poses),
                      lambda: simulate(world, times, poses, None, camera=cam, odometry=odometry, condition=condition,
                                       seed=seed),
                      world, {"condition": condition})
    path = Path(spec)
    if not path.exists():
        raise FileNotFoundError(f"source not found: {spec}")
    if path.is_dir() and (path / "places.lst").is_file():
        return _cold(path, condition, odometry, seed, cam)
    if path.is_dir() and (path / "metadata.yaml").is_file() or path.suffix == ".bag":
        from topomem.io.datasets.rosbag import open_rosbag

        return open_rosbag(path, **(topics or {}))
    if path.is_file() and _looks_like_carmen(path):
        return _carmen(path)
    raise ValueError(
        f"unknown source format: {spec} (expected a COLD folder with places.lst, a CARMEN log, a ROS bag, or sim:office)"
    )


# ----------------------------------------------------------------- COLD
def _cold(path: Path, condition: str, odometry: Odometry, seed: int, sim_camera: Camera = Camera()) -> Source:
    times, raw, labels, names = read_places_lst(path / "places.lst")
    images = path / "std_cam"
    name = f"{path.parent.name}/{path.name}"
    if images.is_dir():
        poses = raw
        cam = Camera()
        line_no = _line_numbers(path / "places.lst")

        def frames():
            from PIL import Image

            odo = odometry.run(poses, np.random.Generator(np.random.PCG64([seed, 7])))
            for i, fn in enumerate(names):
                try:
                    with Image.open(images / fn) as im:
                        img = im.convert("RGB").resize((cam.width, cam.height), Image.BILINEAR)
                except (OSError, Image.DecompressionBombError, SyntaxError) as e:
                    raise ValueError(f"{images / fn} (places.lst:{line_no[i]}) is not a readable image: {e}") from None
                yield _frame(i, times, poses, odo, labels[i], image=np.asarray(img))

        return Source(name, "cold-images", len(times), frames, None, {"images": str(images)})
    for need in ("map/map.yaml", "align.json"):
        if not (path / need).is_file():
            raise FileNotFoundError(f"COLD folder {path} has no std_cam/ images and no {need} to simulate them")
    world = load_ros_map(path / "map" / "map.yaml", path / "map" / "labels.json")
    # Frames report poses in places.lst's frame, which the runs of a lab share (each run's map frame
    # differs), so that a map of one run can localize another; the sensors are simulated in this
    # run's map frame, and figures are drawn there through `to_world`.
    align = Rigid2D.from_align_json(path / "align.json")
    world.anchor = align.inverse()  # the camera's textures live in the lab's shared frame
    t = times - times[0]
    return Source(name, "cold", len(t),
                  lambda: simulate(world, t, align.poses(raw), labels, camera=sim_camera, odometry=odometry,
                                   condition=condition, seed=seed, frame_poses=raw),
                  world, {"condition": condition, "reference_nodes": _reference_nodes(path)}, to_world=align.points)


def _line_numbers(places: Path) -> list[int]:
    """The line number of each frame of places.lst (blank lines are skipped by the reader)."""
    return [n for n, line in enumerate(places.read_text().splitlines(), 1) if line.strip()]


def _reference_nodes(path: Path) -> int | None:
    f = path / "reference_topomap" / "nodes.dat"
    if not f.is_file():
        return None
    return sum(1 for line in f.read_text().splitlines() if line.strip())


def _frame(i, times, poses, odo, label, image=None, laser=None) -> Frame:
    turn, speed = action_at(times, poses, i)
    return Frame(i, float(times[i] - times[0]), poses[i].copy(), odo[i].copy(), turn, speed, image, laser, label)


# ----------------------------------------------------------------- CARMEN
def _open_text(path: Path):
    with open(path, "rb") as fh:
        magic = fh.read(2)
    if magic == b"\x1f\x8b":
        return gzip.open(path, "rt", errors="replace")
    return open(path, "rt", errors="replace")


def _looks_like_carmen(path: Path) -> bool:
    try:
        with _open_text(path) as fh:
            for _, line in zip(range(200), fh):
                if line.startswith(("FLASER", "ODOM", "ROBOTLASER1")):
                    return True
    except (OSError, EOFError, UnicodeDecodeError):
        return False
    return False


def read_carmen(path: str | Path) -> dict[str, np.ndarray]:
    """FLASER scans with corrected poses and ODOM interpolated at each scan's time.

    Returns times (s, from the first scan), poses (N x 3 corrected), odometry (N x 3), ranges (N x beams)."""
    path = Path(path)
    odom, scans = [], []
    try:
        with _open_text(path) as fh:
            for n, line in enumerate(fh, 1):
                parts = line.split()
                if not parts or parts[0] not in ("ODOM", "FLASER"):
                    continue
                try:
                    row = _carmen_line(parts)
                except (ValueError, IndexError):
                    raise ValueError(f"{path}:{n}: malformed {parts[0]} line") from None
                _check_carmen_row(f"{path}:{n}", parts[0], row)
                (odom if parts[0] == "ODOM" else scans).append(row)
    except (EOFError, gzip.BadGzipFile, zlib.error) as e:
        raise ValueError(f"{path} is a truncated or corrupt gzip file: {e}") from None
    if not scans:
        raise ValueError(f"{path} holds no FLASER scans")
    t = np.array([s[0] for s in scans])
    poses = np.array([s[1] for s in scans])
    beams = {len(s[2]) for s in scans}
    if len(beams) != 1:
        raise ValueError(f"{path}: scans have differing beam counts {sorted(beams)}")
    ranges = np.array([s[2] for s in scans])
    if odom:
        o = np.array(odom)
        o = o[np.argsort(o[:, 0], kind="stable")]
        heading = np.unwrap(o[:, 3])
        odo = np.column_stack([np.interp(t, o[:, 0], o[:, 1]), np.interp(t, o[:, 0], o[:, 2]),
                               wrap_angle(np.interp(t, o[:, 0], heading))])
    else:
        odo = poses.copy()
    # Logger clocks jitter (intel: 4 scans stamped up to 0.9 s before the previous one); a frame
    # stream's time never runs backwards, so such a scan keeps the previous scan's time.
    t = np.maximum.accumulate(t)
    return {"times": t - t[0], "poses": poses, "odometry": odo, "ranges": ranges}


MAX_BEAMS = 100_000
MAX_RANGE_M = 1e4


def _carmen_line(parts: list[str]):
    if parts[0] == "ODOM":
        return [float(parts[7]), float(parts[1]), float(parts[2]), float(parts[3])]
    k = int(parts[1])
    if not 1 <= k <= MAX_BEAMS:
        raise ValueError(f"beam count {k}")
    vals = [float(v) for v in parts[2 : 2 + k + 7]]
    return (vals[k + 6], vals[k : k + 3], vals[:k])


def _check_carmen_row(where: str, kind: str, row) -> None:
    """Absurd but parseable values are refused with file:line (SPEC bounds in topomem.model.checks)."""
    if kind == "ODOM":
        t, x, y, a = row
        check_pose_line(where, x, y, a, t)
        return
    t, (x, y, a), ranges = row
    check_pose_line(where, x, y, a, t)
    r = np.asarray(ranges)
    if not (np.all(np.isfinite(r)) and np.all(r >= 0) and np.all(r <= MAX_RANGE_M)):
        raise ValueError(f"{where}: FLASER ranges must be finite metres in [0, {MAX_RANGE_M:g}]")


def _carmen(path: Path) -> Source:
    d = read_carmen(path)

    def frames():
        for i in range(len(d["times"])):
            yield _frame(i, d["times"], d["poses"], d["odometry"], None, laser=d["ranges"][i])

    return Source(path.name, "carmen", len(d["times"]), frames, None, {"beams": int(d["ranges"].shape[1])})
