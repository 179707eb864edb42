"""Write frames (e.g. a simulated run) as a ROS bag in the shapes robots record, with rosbags.

    from topomem.io.datasets import open_source
    from topomem.io.datasets.writebag import write_bag
    write_bag(open_source("sim:office", odometry_noise=1.0), "office.bag")

The robot's odometry goes on /tf (odom -> base_footprint, with base_footprint -> base_link and
base_link -> the laser on /tf_static) or on /odom (nav_msgs/Odometry); the true pose on
/ground_truth (nav_msgs/Odometry in the `map` frame); scans on /scan (no return: inf); images on
/camera/image_raw (rgb8) or /camera/image_raw/compressed (PNG); labels on /place_label.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

TF_MSGDEF = "geometry_msgs/TransformStamped[] transforms\n"  # tf2_msgs/TFMessage, for ROS 1 typestores


def typestore(version: int):
    """A rosbags typestore for ROS 1 (Noetic, with tf2_msgs/TFMessage added) or ROS 2 (Humble)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if version == 1 else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in ts.types:
        ts.register(get_types_from_msg(TF_MSGDEF, "tf2_msgs/msg/TFMessage"))
    return ts


class Messages:
    """Builders of the messages a robot's bag holds, for one typestore."""

    def __init__(self, ts):
        self.ts = ts
        self.T = ts.types
        self.ros1 = "seq" in self.T["std_msgs/msg/Header"].__dataclass_fields__

    def header(self, ns: int, frame_id: str, seq: int = 0):
        T = self.T
        stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        if self.ros1:
            return T["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame_id)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def quat(self, yaw: float, roll: float = 0.0):
        """The rotation by `roll` about x, then `yaw` about z (roll = pi: a laser mounted upside down)."""
        cr, sr, cy, sy = math.cos(roll / 2), math.sin(roll / 2), math.cos(yaw / 2), math.sin(yaw / 2)
        return self.T["geometry_msgs/msg/Quaternion"](x=cy * sr, y=sy * sr, z=sy * cr, w=cy * cr)

    def transform(self, ns: int, parent: str, child: str, x: float, y: float, yaw: float, roll: float = 0.0):
        T = self.T
        tr = T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.0),
                                              rotation=self.quat(yaw, roll))
        return T["geometry_msgs/msg/TransformStamped"](header=self.header(ns, parent), child_frame_id=child,
                                                       transform=tr)

    def tf(self, transforms):
        return self.T["tf2_msgs/msg/TFMessage"](transforms=list(transforms))

    def odometry(self, ns: int, parent: str, child: str, x: float, y: float, yaw: float, seq: int = 0):
        T = self.T
        pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                           orientation=self.quat(yaw))
        V3 = T["geometry_msgs/msg/Vector3"]
        twist = T["geometry_msgs/msg/Twist"](linear=V3(x=0.0, y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=0.0))
        return T["nav_msgs/msg/Odometry"](
            header=self.header(ns, parent, seq), child_frame_id=child,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))

    def scan(self, ns: int, frame_id: str, ranges, angle_min: float, increment: float, range_min: float = 0.05,
             range_max: float = 10.0, seq: int = 0):
        r = np.asarray(ranges, np.float32)
        return self.T["sensor_msgs/msg/LaserScan"](
            header=self.header(ns, frame_id, seq), angle_min=angle_min, angle_max=angle_min + increment * (r.size - 1),
            angle_increment=increment, time_increment=0.0, scan_time=0.2, range_min=range_min, range_max=range_max,
            ranges=r, intensities=np.zeros(0, np.float32))

    def image(self, ns: int, frame_id: str, rgb: np.ndarray, encoding: str = "rgb8", seq: int = 0):
        a = np.asarray(rgb, np.uint8)
        if encoding == "bgr8":
            a = a[..., ::-1]
        elif encoding == "mono8":
            a = a.mean(axis=2).astype(np.uint8) if a.ndim == 3 else a
        ch = 1 if a.ndim == 2 else a.shape[2]
        return self.T["sensor_msgs/msg/Image"](header=self.header(ns, frame_id, seq), height=a.shape[0],
                                               width=a.shape[1], encoding=encoding, is_bigendian=0,
                                               step=a.shape[1] * ch, data=np.ascontiguousarray(a).ravel())

    def compressed(self, ns: int, frame_id: str, rgb: np.ndarray, fmt: str = "png", seq: int = 0):
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(np.asarray(rgb, np.uint8)).save(buf, format=fmt.upper())
        return self.T["sensor_msgs/msg/CompressedImage"](header=self.header(ns, frame_id, seq), format=fmt,
                                                         data=np.frombuffer(buf.getvalue(), np.uint8))

    def string(self, text: str):
        return self.T["std_msgs/msg/String"](data=text)


def write_messages(path: str | Path, messages, storage: str = "sqlite3") -> None:
    """(topic, msgtype, receive time ns, message) into a bag: storage `ros1` (a .bag file),
    `sqlite3` or `mcap` (ROS 2 bag folders). Messages must come from `typestore(1)` for ros1 and
    `typestore(2)` otherwise."""
    path = Path(path)
    if storage == "ros1":
        from rosbags.rosbag1 import Writer

        ts = typestore(1)
        writer, ser = Writer(path), ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        ts = typestore(2)
        plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage]
        writer, ser = Writer(path, version=9, storage_plugin=plugin), ts.serialize_cdr
    with writer as w:
        conns = {}
        for topic, mt, ns, msg in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, mt, typestore=ts)
            w.write(conns[topic], int(ns), ser(msg, mt))


def frame_messages(frames, version: int = 2, odometry: str = "tf", image: str = "raw", truth: bool = True,
                   laser_fov_deg: float = 180.0, laser_max_m: float = 10.0, t0_ns: int = 1_000_000_000):
    """The messages of a robot that yields `frames` (topomem Frames): see the module doc.
    odometry: tf or topic; image: raw, compressed or none."""
    m = Messages(typestore(version))
    inc = None
    yield ("/tf_static", "tf2_msgs/msg/TFMessage", t0_ns,
           m.tf([m.transform(t0_ns, "base_footprint", "base_link", 0.0, 0.0, 0.0),
                 m.transform(t0_ns, "base_link", "laser", 0.0, 0.0, 0.0)]))
    for fr in frames:
        ns = t0_ns + int(round(fr.time * 1e9))
        x, y, a = (float(v) for v in fr.odometry)
        if odometry == "tf":
            yield "/tf", "tf2_msgs/msg/TFMessage", ns, m.tf([m.transform(ns, "odom", "base_footprint", x, y, a)])
        else:
            yield "/odom", "nav_msgs/msg/Odometry", ns, m.odometry(ns, "odom", "base_footprint", x, y, a, fr.index)
        if truth:
            px, py, pa = (float(v) for v in fr.pose)
            yield "/ground_truth", "nav_msgs/msg/Odometry", ns, m.odometry(ns, "map", "base_link", px, py, pa, fr.index)
        if fr.laser is not None:
            r = np.asarray(fr.laser, float)
            inc = math.radians(laser_fov_deg) / r.size
            r = np.where(r >= laser_max_m, np.inf, r)  # the simulator's no return
            yield ("/scan", "sensor_msgs/msg/LaserScan", ns + 1000,
                   m.scan(ns, "laser", r, -math.radians(laser_fov_deg) / 2, inc, 0.05, laser_max_m, fr.index))
        if fr.image is not None and image != "none":
            if image == "raw":
                yield "/camera/image_raw", "sensor_msgs/msg/Image", ns + 2000, m.image(ns, "camera", fr.image, seq=fr.index)
            else:
                yield ("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage", ns + 2000,
                       m.compressed(ns, "camera", fr.image, seq=fr.index))
        if fr.label is not None:
            yield "/place_label", "std_msgs/msg/String", ns, m.string(fr.label)


def write_bag(source, path: str | Path, storage: str = "sqlite3", **kwargs) -> None:
    """A Source's frames as a bag (`frame_messages` for the options)."""
    version = 1 if storage == "ros1" else 2
    write_messages(path, frame_messages(source.frames(), version, **kwargs), storage)
