"""ROS 1 bags and ROS 2 bag folders (sqlite3 or MCAP storage), read with rosbags (no ROS install):
`pip install topomem[ros]`. docs/ros.md describes what is read and how.

One frame per message of the main sensor (the camera if the bag has one, else the laser).

- Odometry: a nav_msgs/Odometry topic, or the odom -> base transform on /tf (tf2_msgs/TFMessage,
  static links from /tf_static composed in), interpolated at each frame's time.
- The laser: every sensor_msgs/LaserScan keeps its own geometry (angle_min, angle_increment,
  range_min, range_max); inf, NaN and ranges outside [range_min, range_max) are no return (inf).
  Each scan is moved to the robot's base frame through the laser's mount on /tf_static (offset,
  yaw, an upside-down mount) and resampled to the layout the memory takes: beams evenly spaced
  over a field of view centred ahead (`LocalizerParams.laser_fov_deg`, geometry.beam_angles), the
  nearest return in each beam. The field of view is the bag's own (360 for a full-circle scan)
  unless `laser_fov_deg` is given (eval passes the map's).
- Times: header.stamp where a topic's messages carry one, the receive time otherwise (shifted
  into the stamps' clock by the main sensor's median delay, so that labels stay aligned).
- Ground truth (`truth`): a pose topic of the bag or a TUM file; frames' `pose` is the truth then
  and `odometry` the robot's own. Without it both are the recorded odometry and
  `info["ground_truth"]` is None.
"""

from __future__ import annotations

import io
import logging
import math
from pathlib import Path

import numpy as np

from topomem.model.frame import Frame, action_at
from topomem.slam.geometry import wrap_angle
from topomem.sim.sensors import Camera

ODOMETRY = ("nav_msgs/msg/Odometry",)
IMAGE = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
SCAN = ("sensor_msgs/msg/LaserScan",)
LABEL = ("std_msgs/msg/String",)
TF = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
POSE = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped", "nav_msgs/msg/Odometry",
        "geometry_msgs/msg/TransformStamped")
ENCODINGS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8uc1": 1, "8uc3": 3}
NONE = "none"  # --image-topic none / --scan-topic none: leave that sensor out
log = logging.getLogger("topomem.rosbag")
HOLD_S = 0.5  # a frame up to this long past the odometry's (or truth's) ends takes the end value


def _listing(topics: dict[str, str]) -> str:
    return ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"


def _pick(topics: dict[str, str], wanted: tuple[str, ...], given: str | None, what: str, required: bool,
          hint: str = "", option: str = "", exclude: tuple = ()) -> str | None:
    if given is not None:
        if given.lower() == NONE and option in ("--image-topic", "--scan-topic"):
            return None
        if given not in topics:
            raise ValueError(f"the bag has no topic {given!r} for {what}; its topics: {_listing(topics)}")
        if topics[given] not in wanted:
            raise ValueError(f"topic {given!r} is {topics[given]}, not {' or '.join(wanted)} ({what})")
        return given
    found = sorted(t for t, m in topics.items() if m in wanted and t not in exclude)
    if hint:
        preferred = [t for t in found if hint in t.lower()]
        found = preferred or found
    if not found:
        if required:
            raise ValueError(f"the bag has no {' or '.join(wanted)} topic for {what}; its topics: {_listing(topics)}")
        return None
    if len(found) > 1 and option == "--odom-topic":
        raise ValueError(f"the bag has several odometry topics ({', '.join(found)}): pass --odom-topic")
    return found[0]


def _yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _rotation(q) -> np.ndarray:
    """The 3 x 3 rotation of a quaternion (normalized; a zero quaternion is the identity)."""
    w, x, y, z = q.w, q.x, q.y, q.z
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n < 1e-12:
        return np.eye(3)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _matrix(tr) -> np.ndarray:
    """A geometry_msgs/Transform as a 4 x 4 matrix."""
    m = np.eye(4)
    m[:3, :3] = _rotation(tr.rotation)
    m[:3, 3] = (tr.translation.x, tr.translation.y, tr.translation.z)
    return m


def _stamp(msg) -> float | None:
    """header.stamp in seconds; None without a header or for a zero stamp."""
    h = getattr(msg, "header", None)
    if h is None:
        return None
    s = h.stamp.sec + h.stamp.nanosec * 1e-9
    return s if s > 0 else None


def _frame_id(name: str) -> str:
    return name.lstrip("/")


def _decode_image(msg, msgtype: str, cam: Camera, topic: str) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    if msgtype.endswith("CompressedImage"):
        try:
            img = Image.open(io.BytesIO(bytes(msg.data))).convert("RGB")
        except (UnidentifiedImageError, OSError) as e:
            raise ValueError(f"topic {topic}: a CompressedImage ({msg.format!r}) that PIL cannot decode: {e}; "
                             f"pass --image-topic none to map from the laser alone") from None
    else:
        enc = msg.encoding.lower()
        channels = ENCODINGS.get(enc)
        if channels is None:
            raise ValueError(f"topic {topic}: image encoding {msg.encoding!r} is not supported (rgb8, bgr8, rgba8, "
                             f"bgra8, mono8, 8UC1, 8UC3, or a CompressedImage topic); pass --image-topic with such a "
                             f"topic, or --image-topic none to map from the laser alone")
        need = msg.height * msg.step
        if msg.step < msg.width * channels or len(msg.data) < need or msg.height < 1 or msg.width < 1:
            raise ValueError(f"topic {topic}: a {msg.width} x {msg.height} {msg.encoding} image with step {msg.step} "
                             f"holds {len(msg.data)} bytes")
        a = np.frombuffer(bytes(msg.data), np.uint8)[:need].reshape(msg.height, msg.step)[:, : msg.width * channels]
        a = a.reshape(msg.height, msg.width, channels)
        if enc.startswith("bgr"):
            a = a[..., [2, 1, 0]]
        a = np.repeat(a, 3, axis=2) if channels == 1 else a[..., :3]
        img = Image.fromarray(np.ascontiguousarray(a))
    return np.asarray(img.resize((cam.width, cam.height), Image.BILINEAR))


# ----------------------------------------------------------------- the laser
def scan_layout(n: int, angle_min: float, increment: float, mount: np.ndarray | None = None) -> tuple[float, int]:
    """(field of view in degrees, beams) of the memory's layout that holds a scan of `n` beams from
    `angle_min` by `increment` (rad) seen through `mount` (4 x 4, laser -> base): 360 for a full
    circle, else twice the widest bearing plus one beam, centred ahead."""
    inc = abs(float(increment))
    if not (math.isfinite(inc) and inc > 0 and n >= 1):
        raise ValueError("bad scan geometry")
    if n * inc >= 2 * math.pi * (1 - 1e-3):
        return 360.0, max(3, int(round(2 * math.pi / inc)))
    a = angle_min + increment * np.arange(n)
    d = np.stack([np.cos(a), np.sin(a), np.zeros(n)])
    if mount is not None:
        d = mount[:3, :3] @ d
    b = np.arctan2(d[1], d[0])
    # the layout's beams run from -fov/2 to fov/2 - one step (geometry.beam_angles)
    half = max(-float(b.min()), float(b.max()) + inc)
    beams = int(math.ceil(2 * half / inc - 1e-3))  # the message holds float32 angles
    if beams * inc >= 2 * math.pi * (1 - 1e-3):
        return 360.0, max(3, int(round(2 * math.pi / inc)))
    return round(math.degrees(beams * inc), 4), max(3, beams)  # float32 angles: 180, not 179.9999986


def resample_scan(ranges, angle_min: float, increment: float, range_min: float, range_max: float,
                  fov_deg: float, beams: int, mount: np.ndarray | None = None) -> np.ndarray:
    """A LaserScan's ranges as the memory takes them: `beams` bearings evenly spaced over
    `fov_deg` from -fov/2 (geometry.beam_angles) about the base frame's origin, each the nearest
    return in it; inf where nothing returned (inf, NaN, or outside [range_min, range_max))."""
    r = np.asarray(ranges, dtype=np.float64)
    a = angle_min + increment * np.arange(r.size)
    ok = np.isfinite(r) & (r >= max(range_min, 0.0)) & (r < range_max) & (r > 0)
    r = np.where(ok, r, 0.0)
    x, y = r * np.cos(a), r * np.sin(a)
    if mount is not None:
        p = mount[:3, :3] @ np.stack([x, y, np.zeros_like(x)]) + mount[:3, 3:4]
        x, y = p[0], p[1]
    b = np.arctan2(y, x)
    fov = math.radians(fov_deg)
    k = np.floor((b + fov / 2) / (fov / beams) + 0.5).astype(np.int64)
    if fov_deg >= 360.0:
        k %= beams
    else:
        ok &= (k >= 0) & (k < beams)
    out = np.full(beams, np.inf)
    np.minimum.at(out, k[ok], np.hypot(x, y)[ok])
    return out


# ----------------------------------------------------------------- transforms
class _Tf:
    """The transform tree of /tf and /tf_static: static links as matrices, moving ones as time
    series of (x, y, yaw)."""

    def __init__(self):
        self.static: dict[str, tuple[str, np.ndarray]] = {}  # child -> (parent, 4 x 4)
        self.moving: dict[str, tuple[str, list]] = {}  # child -> (parent, [(t, x, y, yaw)])

    def add(self, msg, receive_t: float, static: bool) -> None:
        for ts in msg.transforms:
            parent, child = _frame_id(ts.header.frame_id), _frame_id(ts.child_frame_id)
            if static:
                self.static[child] = (parent, _matrix(ts.transform))
            else:
                t = _stamp(ts)
                tr = ts.transform
                entry = self.moving.setdefault(child, (parent, []))
                if entry[0] == parent:
                    entry[1].append((receive_t if t is None else t, tr.translation.x, tr.translation.y,
                                     _yaw(tr.rotation)))

    def parent(self, child: str):
        if child in self.moving:
            return self.moving[child][0], "moving"
        if child in self.static:
            return self.static[child][0], "static"
        return None, None

    def chain(self, ancestor: str, frame: str) -> list[tuple[str, str]] | None:
        """The links (child, kind) from `frame` up to `ancestor`, or None if it is not above."""
        out, f = [], frame
        for _ in range(64):
            if f == ancestor:
                return out
            p, kind = self.parent(f)
            if p is None:
                return None
            out.append((f, kind))
            f = p
        return None

    def frames(self) -> list[str]:
        return sorted(set(self.static) | set(self.moving) | {p for p, _ in self.static.values()}
                      | {p for p, _ in self.moving.values()})

    def mount(self, base: str, frame: str) -> np.ndarray | None:
        """base -> frame as a 4 x 4 matrix through static links; None if `frame` is not under
        `base` in the tree; ValueError if a moving link lies between them."""
        links = self.chain(base, frame)
        if links is None:
            return None
        m = np.eye(4)
        for child, kind in links:  # from the frame up: base_T_frame = ... parent_T_child
            if kind == "moving":
                raise ValueError(f"frame {frame!r} moves against {base!r} on /tf (link {child!r})")
            m = self.static[child][1] @ m
        return m

    def poses(self, odom: str, base: str, at: np.ndarray) -> np.ndarray:
        """odom -> base at times `at` as (x, y, yaw): moving links interpolated, static ones
        composed in (projected on the plane)."""
        links = self.chain(odom, base)
        if links is None:
            raise ValueError(f"/tf has no chain of transforms from {odom!r} to {base!r} (frames: "
                             f"{', '.join(self.frames())}): pass --odom-frame and --base-frame")
        out = np.zeros((len(at), 3))
        for child, kind in links:  # out = parent_T_child * out, from the base up
            if kind == "static":
                m = self.static[child][1]
                x, y, yaw = m[0, 3], m[1, 3], math.atan2(m[1, 0], m[0, 0])
                lx, ly, lyaw = np.full(len(at), x), np.full(len(at), y), np.full(len(at), yaw)
            else:
                s = np.array(self.moving[child][1])
                s = s[np.argsort(s[:, 0], kind="stable")]
                h = np.unwrap(s[:, 3])
                lx, ly, lyaw = (np.interp(at, s[:, 0], s[:, 1]), np.interp(at, s[:, 0], s[:, 2]),
                                np.interp(at, s[:, 0], h))
            c, sn = np.cos(lyaw), np.sin(lyaw)
            out = np.column_stack([lx + c * out[:, 0] - sn * out[:, 1], ly + sn * out[:, 0] + c * out[:, 1],
                                   lyaw + out[:, 2]])
        out[:, 2] = wrap_angle(out[:, 2])
        return out

    def span(self, odom: str, base: str) -> tuple[float, float]:
        ts = [t for child, kind in self.chain(odom, base) or [] if kind == "moving"
              for t in (s[0] for s in self.moving[child][1])]
        return (min(ts), max(ts)) if ts else (-math.inf, math.inf)


def _tf_frames(tf: _Tf, odom_frame: str | None, base_frame: str | None) -> tuple[str, str]:
    """The odom and base frames: as given, else found where the tree leaves one choice."""
    moving = {c: p for c, (p, _) in tf.moving.items()}
    pairs = ", ".join(f"{p} -> {c}" for c, p in sorted(moving.items())) or "none"
    if odom_frame is None:
        parents = sorted(set(moving.values()))
        if "odom" in parents:
            odom_frame = "odom"
        elif len(parents) == 1:
            odom_frame = parents[0]
        else:
            raise ValueError(f"/tf moves several frames ({pairs}): pass --odom-frame and --base-frame")
    if base_frame is None:
        kids = sorted(c for c, p in moving.items() if p == odom_frame)
        if len(kids) != 1:
            raise ValueError(f"/tf has {'no' if not kids else 'several'} moving frames under {odom_frame!r} "
                             f"(moving: {pairs}): pass --base-frame")
        base_frame = kids[0]
    return odom_frame, base_frame


def _interp_poses(t: np.ndarray, p: np.ndarray, at: np.ndarray) -> np.ndarray:
    order = np.argsort(t, kind="stable")
    t, p = t[order], p[order]
    yaw = np.unwrap(p[:, 2])
    return np.column_stack([np.interp(at, t, p[:, 0]), np.interp(at, t, p[:, 1]), wrap_angle(np.interp(at, t, yaw))])


def read_tum(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A TUM trajectory file (`t x y z qx qy qz qw` a line, # comments) as times and (x, y, yaw)."""
    t, p = [], []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        s = line.split("#", 1)[0].split()
        if not s:
            continue
        try:
            v = [float(x) for x in s]
        except ValueError:
            raise ValueError(f"{path}:{n}: not a TUM line (t x y z qx qy qz qw)") from None
        if len(v) != 8 or not all(math.isfinite(x) for x in v):
            raise ValueError(f"{path}:{n}: a TUM line holds 8 finite numbers (t x y z qx qy qz qw), got {len(v)}")
        qx, qy, qz, qw = v[4:]
        t.append(v[0])
        p.append((v[1], v[2], math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))))
    if len(t) < 2:
        raise ValueError(f"{path} holds {len(t)} TUM poses: the truth needs at least 2")
    return np.array(t), np.array(p)


def _pose_of(msg, msgtype: str):
    if msgtype == "geometry_msgs/msg/TransformStamped":
        tr = msg.transform
        return tr.translation.x, tr.translation.y, _yaw(tr.rotation)
    p = msg.pose if msgtype == "geometry_msgs/msg/PoseStamped" else msg.pose.pose
    return p.position.x, p.position.y, _yaw(p.orientation)


# ----------------------------------------------------------------- the bag
def open_rosbag(path: Path, odom_topic: str | None = None, image_topic: str | None = None,
                scan_topic: str | None = None, label_topic: str | None = None, odom_frame: str | None = None,
                base_frame: str | None = None, truth: str | None = None, laser_fov_deg: float | None = None):
    """A Source over a bag (see the module doc). Topics default to the only one of each type
    (odometry: a nav_msgs/Odometry topic, else the odom -> base transform on /tf); `truth` is a
    pose topic or a .tum file; `laser_fov_deg` the field of view to resample scans to."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise ImportError("reading ROS bags needs rosbags: pip install 'topomem[ros]'") from None
    from topomem.io.datasets.sources import Source

    cam = Camera()
    path = Path(path)
    truth_file = None
    if truth is not None and (truth.lower().endswith(".tum") or Path(truth).is_file()):
        if not Path(truth).is_file():
            raise FileNotFoundError(f"--truth file not found: {truth}")
        truth_file = read_tum(Path(truth))
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as e:  # rosbags raises its own error types for damaged bags
        raise ValueError(f"{path} is not a readable ROS bag: {e}") from None
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        truth_topic = None
        if truth is not None and truth_file is None:
            truth_topic = _pick(topics, POSE, truth, "ground truth (--truth)", True)
        use_tf = odom_topic is None and (odom_frame is not None or base_frame is not None)
        odom = None
        if not use_tf:
            odom = _pick(topics, ODOMETRY, odom_topic, "odometry", False, option="--odom-topic",
                         exclude=(truth_topic,))
        tf_topics = [t for t, m in topics.items() if m in TF]
        if odom is None and not use_tf:
            if not any(not t.endswith("tf_static") for t in tf_topics):
                raise ValueError(f"the bag has no odometry: no nav_msgs/msg/Odometry topic and no /tf "
                                 f"(tf2_msgs/msg/TFMessage); its topics: {_listing(topics)}")
            use_tf = True
        image = _pick(topics, IMAGE, image_topic, "the camera", False, option="--image-topic")
        scan = _pick(topics, SCAN, scan_topic, "the laser", False, option="--scan-topic")
        label = _pick(topics, LABEL, label_topic, "place labels", False, hint="label")
        if image is None and scan is None:
            raise ValueError(f"the bag has no camera (sensor_msgs/Image or CompressedImage) or laser "
                             f"(sensor_msgs/LaserScan) topic to make frames of; its topics: {_listing(topics)}")
        wanted_topics = {odom, image, scan, label, truth_topic} | set(tf_topics)
        wanted = [c for c in reader.connections if c.topic in wanted_topics]
        tf = _Tf()
        odom_child = None
        series = {t: ([], [], []) for t in (odom, image, scan, label, truth_topic) if t is not None}
        for conn, recv, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, conn.msgtype)
            t = recv * 1e-9
            if conn.msgtype in TF:
                tf.add(msg, t, conn.topic.endswith("tf_static"))
                continue
            if conn.topic == image:
                value = _decode_image(msg, conn.msgtype, cam, image)
            elif conn.topic == scan:
                value = (np.asarray(msg.ranges, np.float32), float(msg.angle_min), float(msg.angle_increment),
                         float(msg.range_min), float(msg.range_max), _frame_id(msg.header.frame_id))
            elif conn.topic == label:
                value = str(msg.data)
            else:  # odometry or truth
                value = _pose_of(msg, conn.msgtype)
                if conn.topic == odom and odom_child is None:
                    odom_child = _frame_id(msg.child_frame_id)
            for topic in {conn.topic} & set(series):
                s = series[topic]
                s[0].append(t)
                s[1].append(_stamp(msg))
                s[2].append(value)
    finally:
        reader.close()

    main = image or scan
    times = {}
    for topic, (recv, stamps, _) in series.items():
        recv = np.array(recv)
        stamped = len(stamps) > 0 and all(s is not None for s in stamps)
        times[topic] = (np.array(stamps, float) if stamped else recv, stamped, recv)
    if not series[main][0]:
        raise ValueError(f"the {'camera' if image else 'laser'} topic {main!r} holds no message")
    main_t, main_stamped, main_recv = times[main]
    delay = float(np.median(main_recv - main_t)) if main_stamped else 0.0
    for topic, (t, stamped, recv) in list(times.items()):
        if main_stamped and not stamped:  # into the stamps' clock
            times[topic] = (recv - delay, False, recv)

    # the odometry at each frame
    if use_tf:
        if not tf.moving:
            raise ValueError("the bag's /tf holds no moving transform for odometry: pass --odom-topic with a "
                             "nav_msgs/msg/Odometry topic")
        odom_frame, base_frame = _tf_frames(tf, odom_frame and _frame_id(odom_frame),
                                            base_frame and _frame_id(base_frame))
        lo, hi = tf.span(odom_frame, base_frame)
        keep = (main_t >= lo - HOLD_S) & (main_t <= hi + HOLD_S)
        odo_desc = f"/tf {odom_frame} -> {base_frame}"
    else:
        if not series[odom][0]:
            raise ValueError(f"the odometry topic {odom!r} holds no message")
        ot = times[odom][0]
        keep = (main_t >= ot.min() - HOLD_S) & (main_t <= ot.max() + HOLD_S)
        odo_desc = odom
        base_frame = None
    if truth_file is not None or truth_topic is not None:
        tt, tp = truth_file if truth_file is not None else (times[truth_topic][0], np.array(series[truth_topic][2]))
        if len(tt) < 2:
            raise ValueError(f"the truth topic {truth_topic!r} holds {len(tt)} poses: it needs at least 2")
        keep &= (main_t >= tt.min() - HOLD_S) & (main_t <= tt.max() + HOLD_S)
    idx = np.flatnonzero(keep)
    if idx.size == 0:
        raise ValueError(f"no {'camera' if image else 'laser'} message on {main!r} lies within the time span of the "
                         f"odometry{' and the truth' if truth is not None else ''}")
    ft = main_t[idx]
    odo = tf.poses(odom_frame, base_frame, ft) if use_tf else _interp_poses(ot, np.array(series[odom][2]), ft)
    poses = odo
    if truth is not None:
        poses = _interp_poses(tt, tp, ft)

    # the laser, in the memory's layout
    laser_info = None
    scans = None
    if scan is not None and series[scan][0]:
        raw_scans = series[scan][2]
        frame_id = raw_scans[0][5]
        mount = None
        mount_desc = "at the base frame (no /tf_static link to it)"
        if base_frame is None:
            # odometry from a topic: the base is the Odometry's child frame if /tf_static knows it
            for b in dict.fromkeys(f for f in (odom_child, "base_link", "base_footprint") if f):
                try:
                    m = tf.mount(b, frame_id)
                except ValueError as e:
                    raise ValueError(f"topic {scan}: {e}; the laser must be fixed on the robot") from None
                if m is not None:
                    mount, mount_desc = m, f"{b} -> {frame_id} from /tf_static"
                    break
        else:
            try:
                mount = tf.mount(base_frame, frame_id)
            except ValueError as e:
                raise ValueError(f"topic {scan}: {e}; the laser must be fixed on the robot") from None
            if mount is not None:
                mount_desc = f"{base_frame} -> {frame_id} from /tf_static"
        if frame_id == base_frame:
            mount, mount_desc = None, "the base frame itself"
        r0, amin0, inc0 = raw_scans[0][0], raw_scans[0][1], raw_scans[0][2]
        try:
            fov, beams = scan_layout(r0.size, amin0, inc0, mount)
        except ValueError:
            raise ValueError(f"topic {scan}: angle_increment {inc0!r} with {r0.size} ranges is not a scan "
                             f"geometry; pass --scan-topic none to map from the camera alone") from None
        if laser_fov_deg is not None:
            fov = float(laser_fov_deg)
            beams = max(3, int(round(math.radians(fov) / abs(inc0))))
        if beams < 36 or beams > 100_000:
            raise ValueError(f"topic {scan}: {r0.size} beams over {fov:.0f} degrees resample to {beams} (the laser "
                             f"features need 36 to 100000); pass --scan-topic none to map from the camera alone")
        st = times[scan][0]
        pick = idx if main == scan else np.clip(np.searchsorted(st, ft), 0, len(st) - 1)
        if main != scan:  # the scan nearest each camera frame in time
            prev = np.clip(pick - 1, 0, len(st) - 1)
            pick = np.where(np.abs(st[prev] - ft) <= np.abs(st[pick] - ft), prev, pick)
        scans = []
        for k in pick:
            r, amin, inc, rmin, rmax, _ = raw_scans[int(k)]
            if not (math.isfinite(inc) and inc != 0):
                raise ValueError(f"topic {scan}: a scan with angle_increment {inc!r}")
            scans.append(resample_scan(r, amin, inc, rmin, rmax, fov, beams, mount))
        laser_info = {"laser_fov_deg": fov, "laser_beams": beams, "laser_mount": mount_desc}
    imgs = series[image][2] if image else None
    label_t = times[label][0] if label else np.zeros(0)
    labels = series[label][2] if label else []
    lorder = np.argsort(label_t, kind="stable")
    label_t, labels = label_t[lorder], [labels[i] for i in lorder]
    t_rel = ft - ft[0]
    frame_times = np.maximum.accumulate(t_rel)

    def frames():
        for i, k in enumerate(idx):
            j = int(np.searchsorted(label_t, ft[i], side="right")) - 1
            turn, speed = action_at(frame_times, odo, i)
            yield Frame(i, float(frame_times[i]), poses[i].copy(), odo[i].copy(), turn, speed,
                        imgs[int(k)] if image else None, scans[i] if scans is not None else None,
                        labels[j] if j >= 0 else None)

    info = {"odometry": odo_desc, "camera": image, "laser": scan, "labels": label,
            "ground_truth": truth, "time": "header.stamp" if main_stamped else "receive time",
            "start_time": float(ft[0]), "dropped_frames": int(main_t.size - idx.size)}
    if laser_info:
        info.update(laser_info)
    log.info("%s: %d frames from %s; odometry %s; laser %s%s; truth %s; times from %s", path.name, len(idx), main,
             odo_desc, scan, f" ({laser_info['laser_fov_deg']:g} degrees, {laser_info['laser_beams']} beams, mount "
             f"{laser_info['laser_mount']})" if laser_info else "", truth, info["time"])
    return Source(path.name, "rosbag", len(idx), frames, None, info)
