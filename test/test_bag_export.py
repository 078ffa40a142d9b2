import subprocess
import sys

import numpy as np
import pytest
from mcap_ros2.reader import read_ros2_messages
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from dels3d_ros.core.datasets.bag_export import TOPICS
from dels3d_ros.core.datasets.format import Dataset
from dels3d_ros.core.geometry import Pose, rotation_error, translation_error
from dels3d_ros.core.noise import GpsImuNoise

pytestmark = pytest.mark.tools


@pytest.fixture(scope="module")
def bag(tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("bags") / "round_02"
    res = subprocess.run([sys.executable, "-m", "dels3d_ros.cli", "bag", "export", str(tiny_dataset),
                          "--round", "round_02", "--out", str(out), "--seed", "5"], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    return out


def pose_of(p) -> Pose:
    return Pose(np.array([p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]),
                np.array([p.position.x, p.position.y, p.position.z]))


def read_rosbags(path):
    ts = get_typestore(Stores.ROS2_KILTED)
    out = {t: [] for t in TOPICS}
    with Reader(path) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == TOPICS
        for conn, stamp, raw in reader.messages():
            out[conn.topic].append((stamp, ts.deserialize_cdr(raw, conn.msgtype)))
    return out


def read_mcap(path):
    out = {t: [] for t in TOPICS}
    for m in read_ros2_messages(str(next(path.glob("*.mcap")))):
        out[m.channel.topic].append((m.log_time_ns, m.ros_msg))
    return out


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def test_bag_round_trips_through_both_readers_with_identical_pixels_poses_and_stamps(tiny_dataset, bag):
    ds = Dataset.load(tiny_dataset)
    r = ds.rounds["round_02"]
    a, b = read_rosbags(bag), read_mcap(bag)
    for topic in TOPICS:
        assert len(a[topic]) == len(b[topic]) == len(r.frames), topic
    for k, frame in enumerate(r.frames):
        for reader in (a, b):
            t_img, img = reader["/camera/image_raw"][k]
            assert t_img == stamp_ns(img) == r.stamps_ns[k]
            pixels = np.frombuffer(bytes(img.data), np.uint8).reshape(img.height, img.width, 3)
            assert img.encoding == "rgb8" and np.array_equal(pixels, ds.image("round_02", frame))
            _, lab = reader["/ground_truth/labels"][k]
            assert np.array_equal(np.frombuffer(bytes(lab.data), np.uint8).reshape(lab.height, lab.width),
                                  ds.labels("round_02", frame))
            _, gt = reader["/ground_truth/pose"][k]
            np.testing.assert_allclose(pose_of(gt.pose).as_matrix(), r.poses[k].as_matrix(), atol=1e-12)
            _, info = reader["/camera/camera_info"][k]
            np.testing.assert_allclose(np.asarray(info.k).reshape(3, 3), ds.camera.matrix)
        _, na = a["/gnss_imu/pose"][k]
        _, nb = b["/gnss_imu/pose"][k]
        np.testing.assert_array_equal(pose_of(na.pose.pose).as_matrix(), pose_of(nb.pose.pose).as_matrix())


def test_gnss_imu_pose_carries_the_paper_noise_and_its_covariance(tiny_dataset, bag):
    ds = Dataset.load(tiny_dataset)
    r = ds.rounds["round_02"]
    msgs = read_rosbags(bag)["/gnss_imu/pose"]
    t_err = [translation_error(pose_of(m.pose.pose), gt) for (_, m), gt in zip(msgs, r.poses, strict=True)]
    r_err = [rotation_error(pose_of(m.pose.pose), gt) for (_, m), gt in zip(msgs, r.poses, strict=True)]
    assert max(t_err) <= 7.5 and max(r_err) <= np.deg2rad(15.0) + 1e-9
    assert 2.0 < np.mean(t_err) < 5.5 and min(t_err) > 0.0      # U(0, 7.5): mean 3.75, 31 samples
    np.testing.assert_allclose(np.asarray(msgs[0][1].pose.covariance).reshape(6, 6), GpsImuNoise().covariance())
    assert msgs[0][1].header.frame_id == "map"


def test_the_odometry_dead_reckons_the_ground_truth_within_its_noise_and_not_exactly(tiny_dataset, bag):
    from dels3d_ros.core.localization.odometry import Odometry

    r = Dataset.load(tiny_dataset).rounds["round_02"]
    msgs = read_rosbags(bag)["/vehicle/twist"]
    assert all(m.header.frame_id == "camera_optical" for _, m in msgs)
    odo = Odometry()
    for stamp, m in msgs:
        t = m.twist.twist
        odo.add(stamp * 1e-9, [t.linear.x, t.linear.y, t.linear.z], [t.angular.x, t.angular.y, t.angular.z])
    t0, t1 = r.stamps_ns[0] * 1e-9, r.stamps_ns[-1] * 1e-9
    end, distance = odo.integrate(r.poses[0], t0, t1)
    drift, turn = translation_error(end, r.poses[-1]), np.rad2deg(rotation_error(end, r.poses[-1]))
    assert 0.0 < drift < 0.05 * distance and 0.0 < turn < 0.3 * (t1 - t0)    # 1 % speed, 0.05 deg/s bias: 3 sigma


def test_export_refuses_an_unknown_round_and_an_existing_output(tiny_dataset, bag):
    cmd = [sys.executable, "-m", "dels3d_ros.cli", "bag", "export", str(tiny_dataset)]
    bad = subprocess.run(cmd + ["--round", "round_99", "--out", str(bag.parent / "x")], capture_output=True, text=True)
    assert bad.returncode == 2 and "round_99" in bad.stderr
    again = subprocess.run(cmd + ["--out", str(bag)], capture_output=True, text=True)
    assert again.returncode == 2 and "already exists" in again.stderr


def test_a_gnss_on_its_own_clock_is_exported_in_log_order_and_each_frame_plays_with_the_poses_after_it(
        tiny_dataset, bag, tmp_path):
    from dels3d_ros.core.bags import BagSource
    from dels3d_ros.nodes.drive_player import cdr_stamp_ns, load_frames

    out = tmp_path / "gnss50"
    res = subprocess.run([sys.executable, "-m", "dels3d_ros.cli", "bag", "export", str(tiny_dataset), "--round",
                          "round_02", "--out", str(out), "--seed", "5", "--gnss-rate", "50", "--gnss-offset-ms", "13"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    synced, on_clock = read_rosbags(bag), read_rosbags(out)
    frames = [s for s, _ in synced["/camera/camera_info"]]
    gnss = [s for s, m in on_clock["/gnss_imu/pose"]]
    assert [s for s, _ in on_clock["/camera/camera_info"]] == frames
    assert np.allclose(np.diff(gnss), 2e7, atol=1) and (gnss[0] - frames[0]) % 20_000_000 == 13_000_000
    assert gnss[0] < frames[0] and gnss[-1] > frames[-1]
    log = [m.log_time_ns for m in BagSource(out).messages(list(TOPICS))]
    assert log == sorted(log)                              # as a recorder writes them
    # the same noise draws: at each frame the 50 Hz poses pass through the synchronised export's noisy pose
    # (read between the two around it: the noise turns at the frame, up to ~40 m/s, so a few cm off; noise ~4 m)
    poses = dict((s, pose_of(m.pose.pose)) for s, m in on_clock["/gnss_imu/pose"])
    for s, m in synced["/gnss_imu/pose"]:
        after = min(g for g in gnss if g > s)
        before = max(g for g in gnss if g < s)
        assert translation_error(poses[before].interpolate(poses[after], (s - before) / (after - before)),
                                 pose_of(m.pose.pose)) < 0.25
    # played by frame: a frame carries the GPS/IMU poses up to the next frame, the first also those before it
    played = load_frames(out)
    assert [f["stamp"] for f in played] == frames
    for k, f in enumerate(played):
        stamps = [cdr_stamp_ns(d) for t, d in f["msgs"] if t == "/gnss_imu/pose"]
        nxt = frames[k + 1] if k + 1 < len(frames) else float("inf")
        assert stamps and all((k == 0 or s > f["stamp"]) and s < nxt for s in stamps)
    assert sum(t == "/gnss_imu/pose" for f in played for t, _ in f["msgs"]) == len(gnss)


def test_a_compressed_export_carries_jpeg_images_that_decode_to_the_frames(tiny_dataset, tmp_path):
    from sensor_msgs.msg import CompressedImage

    from dels3d_ros.core.datasets.bag_export import COMPRESSED, CarRecording, export_round
    from dels3d_ros.nodes.camera_image import camera_image_rgb

    ds = Dataset.load(tiny_dataset)
    report = export_round(ds, "round_02", tmp_path / "jpeg", show_progress=False, car=CarRecording(compressed=True))
    assert report.topics["/camera/image_raw/compressed"] == report.frames and "/camera/image_raw" not in report.topics
    ts = get_typestore(Stores.ROS2_KILTED)
    with Reader(tmp_path / "jpeg") as reader:
        assert {c.topic: c.msgtype for c in reader.connections}.items() >= COMPRESSED.items()
        conns = [c for c in reader.connections if c.topic in COMPRESSED]
        for k, (conn, _, raw) in enumerate(reader.messages(conns)):
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            image = camera_image_rgb(CompressedImage(format=msg.format, data=bytes(msg.data)))
            truth = ds.image("round_02", ds.rounds["round_02"].frames[k])
            assert image.shape == truth.shape and np.abs(image.astype(int) - truth).mean() < 4
            assert len(msg.data) < truth.size / 4                       # compressed, not a copy
