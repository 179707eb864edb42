"""Bags in the shapes robots record them (written here with the rosbags writer): odometry on /tf
with static links, 360-degree scans with inf / NaN / out-of-range beams and a rotated, offset
laser, header stamps against receive times, raw and compressed images, ROS 1, ROS 2 sqlite3 and
MCAP; every unsupported shape's one-line error; truth topics and TUM files; the CLI."""

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

pytest.importorskip("rosbags")

from topomem.cli import app  # noqa: E402
from topomem.io.datasets import open_source  # noqa: E402
from topomem.io.datasets.rosbag import resample_scan, scan_layout  # noqa: E402
from topomem.io.datasets.writebag import Messages, typestore, write_messages  # noqa: E402
from topomem.slam.geometry import beam_angles  # noqa: E402

N = 40
STORAGES = ["ros1", "sqlite3", "mcap"]


def bag_path(tmp_path, storage, name="run"):
    return tmp_path / (f"{name}.bag" if storage == "ros1" else name)


def true_pose(i):
    """A robot driving a gentle arc, 5 Hz."""
    return 0.05 * i, 0.01 * i * i / 40, 0.02 * i


def robot(storage, n=N, odometry="tf", image="compressed", scan360=True, stamps="header", delay_ns=0,
          laser_yaw=0.0, laser_x=0.0, laser_roll=0.0, encoding="rgb8", extra=()):
    """The messages of a small robot; its odometry is its true pose."""
    m = Messages(typestore(1 if storage == "ros1" else 2))
    out = [("/tf_static", "tf2_msgs/msg/TFMessage", 1, m.tf([
        m.transform(0, "base_footprint", "base_link", 0.0, 0.0, 0.0),
        m.transform(0, "base_link", "laser", laser_x, 0.0, laser_yaw, laser_roll)]))]
    beams = 360 if scan360 else 180
    inc = (2 if scan360 else 1) * math.pi / beams
    amin = -math.pi if scan360 else -math.pi / 2
    for i in range(n):
        ns = 10**9 + i * 200_000_000
        st = ns if stamps == "header" else 0
        x, y, a = true_pose(i)
        if odometry == "tf":
            out.append(("/tf", "tf2_msgs/msg/TFMessage", ns + delay_ns,
                        m.tf([m.transform(st, "odom", "base_footprint", x, y, a)])))
        elif odometry == "topic":
            out.append(("/odom", "nav_msgs/msg/Odometry", ns + delay_ns, m.odometry(st, "odom", "base_footprint", x, y, a)))
        r = np.full(beams, 3.0)
        r[0] = np.inf  # no return
        r[1] = np.nan  # no return
        r[2] = 11.0  # beyond range_max: no return
        r[3] = 0.01  # below range_min: no return
        r[4] = 1.5 + 0.01 * i  # a hit
        out.append(("/scan", "sensor_msgs/msg/LaserScan", ns + delay_ns + 1000,
                    m.scan(st, "laser", r, amin, inc, 0.05, 10.0)))
        img = np.zeros((24, 32, 3), np.uint8)
        img[..., 0] = (4 * i) % 256
        img[:, 16:, 1] = 200
        if image == "compressed":
            out.append(("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage", ns + delay_ns + 2000,
                        m.compressed(st, "camera", img)))
        elif image == "raw":
            out.append(("/camera/image_raw", "sensor_msgs/msg/Image", ns + delay_ns + 2000,
                        m.image(st, "camera", img, encoding)))
        if i % 20 == 0:
            out.append(("/place_label", "std_msgs/msg/String", ns + delay_ns, m.string(f"room{i // 20}")))
    out.extend(extra)
    out.sort(key=lambda e: e[2])
    return out


@pytest.mark.parametrize("storage", STORAGES)
def test_tf_odometry_360_scan_compressed_image(tmp_path, storage):
    path = bag_path(tmp_path, storage)
    write_messages(path, robot(storage), storage)
    src = open_source(str(path))
    assert src.kind == "rosbag" and src.n_frames == N
    assert src.info["odometry"] == "/tf odom -> base_footprint"
    assert src.info["camera"] == "/camera/image_raw/compressed" and src.info["time"] == "header.stamp"
    assert src.info["laser_fov_deg"] == 360.0 and src.info["laser_beams"] == 360
    assert src.info["ground_truth"] is None
    frames = list(src.frames())
    f = frames[10]
    assert f.pose == pytest.approx(true_pose(10), abs=1e-9) and np.array_equal(f.pose, f.odometry)
    assert f.time == pytest.approx(2.0)
    # PNG is lossless: the bag's image, resized to the camera's 64 x 48
    assert f.image.shape == (48, 64, 3) and np.all(f.image[..., 0] == 40) and np.all(f.image[:, -1, 1] == 200)
    # beams 0..3 are no return, never a hit; 4 is the hit; the 360-degree layout is the bag's own
    assert np.all(np.isinf(f.laser[:4])) and f.laser[4] == pytest.approx(1.6, abs=1e-5)
    assert np.all(f.laser[5:] == pytest.approx(3.0, abs=1e-5))
    assert [fr.label for fr in frames[18:22]] == ["room0", "room0", "room1", "room1"]


def test_laser_mount_from_tf_static(tmp_path):
    """The laser turned 90 degrees left and 0.2 m ahead of the base: its beam straight ahead sees
    a point 0.2 m ahead and 3 m to the left of the base."""
    path = tmp_path / "m"
    write_messages(path, robot("sqlite3", n=5, laser_yaw=math.pi / 2, laser_x=0.2), "sqlite3")
    src = open_source(str(path))
    assert src.info["laser_mount"] == "base_footprint -> laser from /tf_static"
    f = next(iter(src.frames()))
    ang = beam_angles(f.laser.size, src.info["laser_fov_deg"])
    hit = np.isclose(f.laser, math.hypot(0.2, 3.0), atol=1e-3)
    # the laser's beam at 0 rad (index 180 of 360 from -pi): 3 m at bearing atan2(3, 0.2) from the base
    assert hit.any()
    assert np.min(np.abs(ang[hit] - math.atan2(3.0, 0.2))) < math.radians(1.0)
    # the laser's beam 4 (a hit at 1.5 m, at -pi + 4 deg in the laser) lands about 90 degrees on
    b = math.atan2(0.2 * 0 + 1.5 * math.sin(-math.pi + math.radians(4) + math.pi / 2),
                   0.2 + 1.5 * math.cos(-math.pi + math.radians(4) + math.pi / 2))
    k = int(np.argmin(np.abs(np.angle(np.exp(1j * (ang - b))))))
    assert f.laser[k] < 2.0


def test_upside_down_laser_mirrors_the_scan(tmp_path):
    path = tmp_path / "u"
    write_messages(path, robot("sqlite3", n=3, scan360=False, laser_roll=math.pi), "sqlite3")
    src = open_source(str(path))
    f = next(iter(src.frames()))
    # beam 4 at -90 + 4 degrees in the laser: mirrored to +86 degrees in the base frame
    ang = beam_angles(f.laser.size, src.info["laser_fov_deg"])
    k = int(np.argmin(np.abs(ang - math.radians(86))))
    assert f.laser[k] == pytest.approx(1.5, abs=1e-5)
    assert np.all(np.isinf(f.laser[-4:]))


def test_resample_identity_and_properties():
    rng = np.random.default_rng(3)
    for beams, fov in ((180, 180.0), (360, 360.0), (720, 360.0), (270, 270.0)):
        inc = math.radians(fov) / beams
        r = rng.uniform(0.1, 9.0, beams)
        assert scan_layout(beams, -math.radians(fov) / 2, inc) == (fov, beams)
        out = resample_scan(r, -math.radians(fov) / 2, inc, 0.05, 10.0, fov, beams)
        assert out == pytest.approx(r, abs=1e-9)
        r2 = r.copy()
        r2[rng.integers(0, beams, 20)] = rng.choice([np.inf, np.nan, 10.0, 25.0, 0.0, 0.01], 20)
        out2 = resample_scan(r2, -math.radians(fov) / 2, inc, 0.05, 10.0, fov, beams)
        bad = ~(np.isfinite(r2) & (r2 >= 0.05) & (r2 < 10.0))
        assert np.all(np.isinf(out2[bad])) and out2[~bad] == pytest.approx(r2[~bad])
    # a 180-degree scan kept in a 360-degree layout: the back half is no return
    r = np.full(180, 2.0)
    out = resample_scan(r, -math.pi / 2, math.pi / 180, 0.05, 10.0, 360.0, 360)
    assert np.sum(np.isfinite(out)) == 180 and np.all(np.isinf(out[:90])) and np.all(np.isinf(out[270:]))


def test_receive_time_fallback_and_delay(tmp_path):
    """Stamps 3 s behind the receive times (a laptop's clock): labels, which carry no header,
    stay aligned; zero stamps fall back to the receive time."""
    write_messages(tmp_path / "d", robot("sqlite3", delay_ns=3 * 10**9), "sqlite3")
    src = open_source(str(tmp_path / "d"))
    assert src.info["time"] == "header.stamp" and src.info["start_time"] == pytest.approx(1.0)
    assert [f.label for f in src.frames()][18:22] == ["room0", "room0", "room1", "room1"]
    write_messages(tmp_path / "z", robot("sqlite3", stamps="zero"), "sqlite3")
    src = open_source(str(tmp_path / "z"))
    assert src.info["time"] == "receive time"
    frames = list(src.frames())
    assert frames[10].pose == pytest.approx(true_pose(10), abs=1e-3) and frames[10].time == pytest.approx(2.0, abs=1e-5)


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8"])
def test_raw_encodings(tmp_path, encoding):
    write_messages(tmp_path / "e", robot("sqlite3", n=3, image="raw", encoding=encoding), "sqlite3")
    f = list(open_source(str(tmp_path / "e")).frames())[2]
    if encoding == "mono8":
        assert np.all(f.image[:, 0] == f.image[:, 0, :1]) and f.image[0, 0, 0] == 8 // 3
    else:
        assert np.all(f.image[..., 0] == 8) and np.all(f.image[:, -1, 1] == 200) and np.all(f.image[..., 2] == 0)


def test_truth_topic_and_tum_file(tmp_path):
    """Drifting odometry on /odom, the truth on /mocap (PoseStamped) or in a TUM file."""
    storage = "sqlite3"
    m = Messages(typestore(2))
    extra = []
    lines = ["# t x y z qx qy qz qw"]
    for i in range(N):
        ns = 10**9 + i * 200_000_000
        x, y, a = true_pose(i)
        x, y = x + 1.0, y - 2.0  # the truth's frame differs
        P = m.T["geometry_msgs/msg/PoseStamped"]
        pose = m.T["geometry_msgs/msg/Pose"](position=m.T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                             orientation=m.quat(a))
        extra.append(("/mocap", "geometry_msgs/msg/PoseStamped", ns, P(header=m.header(ns, "world"), pose=pose)))
        lines.append(f"{ns * 1e-9:.9f} {x} {y} 0 0 0 {math.sin(a / 2)} {math.cos(a / 2)}")
    write_messages(tmp_path / "t", robot(storage, odometry="topic", extra=extra), storage)
    (tmp_path / "truth.tum").write_text("\n".join(lines) + "\n")
    for truth in ("/mocap", str(tmp_path / "truth.tum")):
        src = open_source(str(tmp_path / "t"), topics={"truth": truth})
        assert src.info["ground_truth"] == truth and src.info["odometry"] == "/odom"
        f = list(src.frames())[7]
        x, y, a = true_pose(7)
        assert f.pose == pytest.approx([x + 1.0, y - 2.0, a], abs=1e-6)
        assert f.odometry == pytest.approx([x, y, a], abs=1e-6)


def error_of(tmp_path, messages, storage="sqlite3", **topics):
    path = bag_path(tmp_path, storage, "err")
    write_messages(path, messages, storage)
    with pytest.raises((ValueError, FileNotFoundError)) as e:
        open_source(str(path), topics=topics)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def test_errors_name_the_topic_and_what_to_pass(tmp_path):
    m = Messages(typestore(2))
    # no odometry at all
    msgs = [e for e in robot("sqlite3", n=3, odometry="none")]
    assert "no odometry" in error_of(tmp_path / "a", msgs) and "nav_msgs/msg/Odometry" in error_of(tmp_path / "a2", msgs)
    # two odometry topics
    extra = [("/wheel_odom", "nav_msgs/msg/Odometry", 10**9, m.odometry(10**9, "odom", "base", 0.0, 0.0, 0.0))]
    msg = error_of(tmp_path / "b", robot("sqlite3", n=3, odometry="topic", extra=extra))
    assert "several odometry topics (/odom, /wheel_odom)" in msg and "--odom-topic" in msg
    # /tf moving two frames under different parents
    extra = [("/tf", "tf2_msgs/msg/TFMessage", 10**9 + k, m.tf([m.transform(10**9 + k, "map", "odom2", 0.0, 0.0, 0.0)]))
             for k in (0, 5)]
    msgs = [e for e in robot("sqlite3", n=3) if e[0] != "/tf"] + [
        ("/tf", "tf2_msgs/msg/TFMessage", 10**9 + k, m.tf([m.transform(10**9 + k, "world", "robot", 0.0, 0.0, 0.0)]))
        for k in (0, 5)] + extra
    msgs.sort(key=lambda e: e[2])
    msg = error_of(tmp_path / "c", msgs)
    assert "/tf moves several frames" in msg and "--odom-frame and --base-frame" in msg
    # a frame not on /tf
    msg = error_of(tmp_path / "d", robot("sqlite3", n=3), base_frame="base_scan")
    assert "no chain of transforms from 'odom' to 'base_scan'" in msg and "--odom-frame and --base-frame" in msg
    # an image encoding not read
    msgs = robot("sqlite3", n=3, image="raw", encoding="rgb8")
    msgs = [(t, mt, ns, (setattr(msg, "encoding", "yuv422") or msg) if t == "/camera/image_raw" else msg)
            for t, mt, ns, msg in msgs]
    msg = error_of(tmp_path / "e", msgs)
    assert "topic /camera/image_raw: image encoding 'yuv422' is not supported" in msg
    assert "--image-topic none" in msg
    # a topic of the wrong type, a missing topic, a missing truth
    assert "not sensor_msgs/msg/LaserScan" in error_of(tmp_path / "f", robot("sqlite3", n=3), scan_topic="/place_label")
    assert "no topic '/gt'" in error_of(tmp_path / "g", robot("sqlite3", n=3), truth="/gt")
    assert "--truth file not found" in error_of(tmp_path / "h", robot("sqlite3", n=3), truth=str(tmp_path / "no.tum"))
    # a scan whose increment makes no geometry
    msgs = robot("sqlite3", n=3)
    msgs = [(t, mt, ns, (setattr(msg, "angle_increment", 0.0) or msg) if t == "/scan" else msg) for t, mt, ns, msg in msgs]
    msg = error_of(tmp_path / "i", msgs)
    assert "topic /scan: angle_increment 0.0" in msg and "--scan-topic none" in msg
    # the laser left out: frames come from the camera alone
    write_messages(tmp_path / "j", robot("sqlite3", n=3), "sqlite3")
    src = open_source(str(tmp_path / "j"), topics={"scan_topic": "none"})
    assert src.info["laser"] is None and next(iter(src.frames())).laser is None


def test_cli_truth_and_no_truth(tmp_path):
    write_messages(tmp_path / "b", robot("mcap", n=60), "mcap")
    r = CliRunner().invoke(app, ["map", str(tmp_path / "b"), "--out", str(tmp_path / "o"), "--odometry", "wheel"])
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["ground_truth"] is None and m["odometry"] == "wheel" and m["scored_against"].startswith("nothing")
    assert m["localization"]["median_error_m"] is None and m["epmn"]["accuracy_0.1m"] is None
    assert 0.0 <= m["localization"]["localized_share"] <= 1.0 and m["localization"]["loop_closures"] >= 0
    assert 0.0 <= m["localization"]["confidence_median"] <= 1.0
    assert m["params"]["localizer"]["laser_fov_deg"] == 360.0
    assert "no ground truth" in r.output
    r = CliRunner().invoke(app, ["map", "sim:office", "--out", str(tmp_path / "p"), "--truth", "/gt"])
    assert r.exit_code == 2 and "--truth applies to ROS bags" in r.output
    r = CliRunner().invoke(app, ["map", str(tmp_path / "b"), "--out", str(tmp_path / "q"), "--odometry", "slam"])
    assert r.exit_code == 2 and "--odometry must be recorded or wheel" in r.output


def test_eval_resamples_to_the_maps_field_of_view(tmp_path):
    """A 180-degree bag read for a map learned with a 360-degree laser: the scans take the map's
    layout, the back half no return; a 360-degree bag read for a 180-degree map keeps the front."""
    write_messages(tmp_path / "f", robot("sqlite3", n=3, scan360=False), "sqlite3")
    f = next(iter(open_source(str(tmp_path / "f"), topics={"laser_fov_deg": 360.0}).frames()))
    assert f.laser.size == 360 and np.all(np.isinf(f.laser[:90])) and np.all(np.isinf(f.laser[270:]))
    assert np.all(np.isfinite(f.laser[94:270]))
    write_messages(tmp_path / "c", robot("sqlite3", n=3, scan360=True), "sqlite3")
    src = open_source(str(tmp_path / "c"), topics={"laser_fov_deg": 180.0})
    f = next(iter(src.frames()))
    assert src.info["laser_fov_deg"] == 180.0 and f.laser.size == 180 and np.all(f.laser == pytest.approx(3.0))
