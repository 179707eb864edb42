"""ROS 1 and ROS 2 bags written with rosbags itself, read back as frames and mapped."""

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

pytest.importorskip("rosbags")
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from topomem.cli import app  # noqa: E402
from topomem.io.datasets import open_source  # noqa: E402

N = 60


def messages(ts, with_image=True):
    """(topic, msgtype, time ns, message) for a robot driving east at 0.25 m/s, 5 Hz."""
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    P, Q = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    Pose, PWC = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/PoseWithCovariance"]
    V3, Tw, TWC = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/TwistWithCovariance"]
    out = []
    for i in range(N):
        ns = 1_000_000_000 + i * 200_000_000
        stamp = Time(sec=ns // 10**9, nanosec=ns % 10**9)
        ros1 = "seq" in Header.__dataclass_fields__
        hdr = Header(seq=i, stamp=stamp, frame_id="odom") if ros1 else Header(stamp=stamp, frame_id="odom")
        yaw = 0.01 * i
        q = Q(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
        odo = T["nav_msgs/msg/Odometry"](
            header=hdr, child_frame_id="base",
            pose=PWC(pose=Pose(position=P(x=0.05 * i, y=0.0, z=0.0), orientation=q), covariance=np.zeros(36)),
            twist=TWC(twist=Tw(linear=V3(x=0.25, y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=0.0)), covariance=np.zeros(36)))
        out.append(("/odom", "nav_msgs/msg/Odometry", ns, odo))
        ranges = (2.0 + np.sin(np.arange(180) / 15.0 + 0.05 * i)).astype(np.float32)
        ranges[5] = np.inf  # no return
        scan = T["sensor_msgs/msg/LaserScan"](
            header=hdr, angle_min=-math.pi / 2, angle_max=math.pi / 2, angle_increment=math.pi / 180,
            time_increment=0.0, scan_time=0.2, range_min=0.05, range_max=10.0, ranges=ranges,
            intensities=np.zeros(0, np.float32))
        out.append(("/scan", "sensor_msgs/msg/LaserScan", ns + 1000, scan))
        if with_image:
            img = np.zeros((24, 32, 3), np.uint8)
            img[:, :, 0] = (i * 4) % 256
            img[:, (i % 32):, 2] = 200
            im = T["sensor_msgs/msg/Image"](header=hdr, height=24, width=32, encoding="bgr8", is_bigendian=0,
                                            step=96, data=img.ravel())
            out.append(("/camera/image_raw", "sensor_msgs/msg/Image", ns + 2000, im))
        if i % 30 == 0:
            out.append(("/place_label", "std_msgs/msg/String", ns, T["std_msgs/msg/String"](data=f"room{i // 30}")))
    return out


def write_ros2(path, with_image=True):
    from rosbags.rosbag2 import Writer

    ts = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(path, version=9) as w:
        conns = {}
        for topic, mt, ns, msg in messages(ts, with_image):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, mt, typestore=ts)
            w.write(conns[topic], ns, ts.serialize_cdr(msg, mt))


def write_ros1(path):
    from rosbags.rosbag1 import Writer

    ts = get_typestore(Stores.ROS1_NOETIC)
    with Writer(path) as w:
        conns = {}
        for topic, mt, ns, msg in messages(ts):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, mt, typestore=ts)
            w.write(conns[topic], ns, ts.serialize_ros1(msg, mt))


@pytest.mark.parametrize("version", [1, 2])
def test_bag_frames(tmp_path, version):
    path = tmp_path / ("run.bag" if version == 1 else "run2")
    (write_ros1 if version == 1 else write_ros2)(path)
    src = open_source(str(path))
    assert src.kind == "rosbag" and src.n_frames == N
    assert src.info["camera"] == "/camera/image_raw" and src.info["labels"] == "/place_label"
    frames = list(src.frames())
    f = frames[10]
    assert f.image.shape == (48, 64, 3)
    # bgr8 -> rgb: the bag's blue plane (40 in frame 10) lands in channel 2, its red band in channel 0
    assert np.all(f.image[..., 2] == 40) and np.all(f.image[:, -1, 0] == 200) and np.all(f.image[:, 0, 0] == 0)
    assert f.pose[:2] == pytest.approx([0.5, 0.0], abs=1e-6) and f.pose[2] == pytest.approx(0.1, abs=1e-6)
    assert f.laser.shape == (180,) and f.laser[5] == np.inf and src.info["laser_fov_deg"] == pytest.approx(180)
    assert [fr.label for fr in frames[28:32]] == ["room0", "room0", "room1", "room1"]
    assert frames[5].speed_mps == pytest.approx(0.25, rel=1e-3)


def test_bag_topics_chosen_and_missing(tmp_path):
    write_ros2(tmp_path / "b", with_image=False)
    src = open_source(str(tmp_path / "b"))
    assert src.info["camera"] is None and src.info["laser"] == "/scan"
    assert next(iter(src.frames())).image is None
    with pytest.raises(ValueError, match=r"no topic '/front'.*/scan \(sensor_msgs/msg/LaserScan\)"):
        open_source(str(tmp_path / "b"), topics={"image_topic": "/front"})
    r = CliRunner().invoke(app, ["map", str(tmp_path / "b"), "--out", str(tmp_path / "o"), "--scan-topic", "/odom"])
    assert r.exit_code == 2 and "not sensor_msgs/msg/LaserScan" in r.output
    r = CliRunner().invoke(app, ["map", str(tmp_path / "b"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["frames"] == N and m["smn"]["label_accuracy"] is not None
