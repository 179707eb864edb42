"""ROS 1 bags and ROS 2 bag folders, read with rosbags (no ROS install): `pip install topomem[ros]`.

One frame per message of the main sensor (the camera if the bag has one, else the laser). Odometry
(nav_msgs/Odometry) is interpolated at each frame's time and serves as both pose and odometry; the
place label is the latest std_msgs/String on the label topic at or before the frame. Times are the
bag's receive times.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

from ..frame import Frame, action_at
from ..geometry import wrap_angle
from ..sim.sensors import Camera

ODOMETRY = ("nav_msgs/msg/Odometry",)
IMAGE = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
SCAN = ("sensor_msgs/msg/LaserScan",)
LABEL = ("std_msgs/msg/String",)


def _pick(topics: dict[str, str], wanted: tuple[str, ...], given: str | None, what: str, required: bool,
          hint: str = "") -> str | None:
    listing = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"
    if given is not None:
        if given not in topics:
            raise ValueError(f"the bag has no topic {given!r} for {what}; its topics: {listing}")
        if topics[given] not in wanted:
            raise ValueError(f"topic {given!r} is {topics[given]}, not {' or '.join(wanted)} ({what})")
        return given
    found = sorted(t for t, m in topics.items() if m in wanted)
    if hint:
        preferred = [t for t in found if hint in t.lower()]
        found = preferred or found
    if not found:
        if required:
            raise ValueError(f"the bag has no {' or '.join(wanted)} topic for {what}; its topics: {listing}")
        return None
    return found[0]


def _yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _decode_image(msg, msgtype: str, cam: Camera) -> np.ndarray:
    from PIL import Image

    if msgtype.endswith("CompressedImage"):
        img = Image.open(io.BytesIO(bytes(msg.data))).convert("RGB")
    else:
        enc = msg.encoding.lower()
        channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8uc1": 1, "8uc3": 3}.get(enc)
        if channels is None:
            raise ValueError(f"unsupported image encoding {msg.encoding!r} (rgb8, bgr8, rgba8, bgra8, mono8)")
        a = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.step)[:, : msg.width * channels]
        a = a.reshape(msg.height, msg.width, channels)
        if enc.startswith("bgr"):
            a = a[..., [2, 1, 0]]
        a = np.repeat(a, 3, axis=2) if channels == 1 else a[..., :3]
        img = Image.fromarray(np.ascontiguousarray(a))
    return np.asarray(img.resize((cam.width, cam.height), Image.BILINEAR))


def open_rosbag(path: Path, odom_topic: str | None = None, image_topic: str | None = None,
                scan_topic: str | None = None, label_topic: str | None = None):
    """A Source over a bag; topics default to the first of each message type."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise ImportError("reading ROS bags needs rosbags: pip install 'topomem[ros]'") from None
    from .sources import Source

    cam = Camera()
    path = Path(path)
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as e:  # rosbags raises its own error types for damaged bags
        raise ValueError(f"{path} is not a readable ROS bag: {e}") from None
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        odom = _pick(topics, ODOMETRY, odom_topic, "odometry", True)
        image = _pick(topics, IMAGE, image_topic, "the camera", False)
        scan = _pick(topics, SCAN, scan_topic, "the laser", False)
        label = _pick(topics, LABEL, label_topic, "place labels", False, hint="label")
        if image is None and scan is None:
            listing = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items()))
            raise ValueError(f"the bag has no camera (sensor_msgs/Image) or laser (sensor_msgs/LaserScan) topic; "
                             f"its topics: {listing}")
        wanted = [c for c in reader.connections if c.topic in {odom, image, scan, label}]
        odo_t, odo_p, img_t, imgs, scan_t, scans, lab_t, labs = [], [], [], [], [], [], [], []
        for conn, stamp, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, conn.msgtype)
            t = stamp * 1e-9
            if conn.topic == odom:
                p = msg.pose.pose
                odo_t.append(t)
                odo_p.append((p.position.x, p.position.y, _yaw(p.orientation)))
            elif conn.topic == image:
                img_t.append(t)
                imgs.append(_decode_image(msg, conn.msgtype, cam))
            elif conn.topic == scan:
                scan_t.append(t)
                r = np.asarray(msg.ranges, float)
                scans.append(np.where(np.isfinite(r), r, msg.range_max))
            else:
                lab_t.append(t)
                labs.append(str(msg.data))
    finally:
        reader.close()
    if len(odo_t) < 1:
        raise ValueError(f"the odometry topic {odom!r} holds no message")
    main_t = np.array(img_t if image else scan_t)
    if main_t.size == 0:
        raise ValueError(f"the {'camera' if image else 'laser'} topic {image or scan!r} holds no message")
    ot = np.array(odo_t)
    op = np.array(odo_p)
    order = np.argsort(ot, kind="stable")
    ot, op = ot[order], op[order]
    yaw = np.unwrap(op[:, 2])
    poses = np.column_stack([np.interp(main_t, ot, op[:, 0]), np.interp(main_t, ot, op[:, 1]),
                             wrap_angle(np.interp(main_t, ot, yaw))])
    scan_arr = np.array(scans) if scans else None
    st = np.array(scan_t)
    lt = np.array(lab_t)
    times = main_t - main_t[0]

    def frames():
        for i, t in enumerate(main_t):
            laser = None
            if scan_arr is not None:
                laser = scan_arr[i] if not image else scan_arr[int(np.argmin(np.abs(st - t)))]
            k = int(np.searchsorted(lt, t, side="right")) - 1
            turn, speed = action_at(times, poses, i)
            yield Frame(i, float(times[i]), poses[i].copy(), poses[i].copy(), turn, speed,
                        imgs[i] if image else None, laser, labs[k] if k >= 0 else None)

    info = {"odometry": odom, "camera": image, "laser": scan, "labels": label}
    return Source(path.name, "rosbag", len(main_t), frames, None, info)
