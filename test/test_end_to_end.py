"""A tiny SynthTown drive replayed through map_server + renderer over real DDS, and recorded."""

import signal
import time

import pytest
import rclpy
from mcap_ros2.reader import read_ros2_messages
from node_process import NodeProcess
from rosbags.rosbag2 import Reader

from dels3d_ros.cli.processes import stop
from dels3d_ros.core.bags import BagSource, typestore_with
from dels3d_ros.nodes.recorder import interface_msg_dirs


@pytest.fixture
def ros():
    rclpy.init()
    yield
    rclpy.shutdown()


def test_every_replayed_frame_gets_a_label_map_with_its_stamp_and_the_recording_reads_back(
        ros, tiny_dataset, drive_bag, tmp_path):
    server = NodeProcess("map_server", {"map_path": str(tiny_dataset / "map")})
    renderer = NodeProcess("renderer", {"tile_radius": 60.0, "refetch_distance": 10.0})
    rec = NodeProcess("recorder", {"output": str(tmp_path / "rec"), "topics": '["/dels3d/render/coarse"]'})
    try:
        assert server.wait_for("serving") and renderer.wait_for("map info"), server.output + renderer.output
        assert rec.wait_for("recording /dels3d/render/coarse"), rec.output
        watcher = rclpy.create_node("e2e_watcher")
        deadline = time.monotonic() + 20
        while watcher.count_subscribers("/dels3d/render/coarse") < 1 and time.monotonic() < deadline:
            time.sleep(0.1)       # the recorder's subscription has been matched on the graph
        watcher.destroy_node()
        play = NodeProcess("bag_replay", {"bag_path": str(drive_bag), "rate": 2.0, "wait_for_subscribers": 1,
                                          "topics": '["/camera/camera_info", "/gnss_imu/pose"]'})
        assert play.p.wait(120) == 0, play.output
        expected = {m.log_time_ns for m in BagSource(drive_bag).messages(["/gnss_imu/pose"])}
        time.sleep(2.0)     # the last renders are in flight
    finally:
        rec.p.send_signal(signal.SIGTERM)
        rec.p.wait(30)
        for proc in (renderer, server):
            stop(proc.p)
    assert rec.p.returncode == 0, rec.output
    ts = typestore_with(interface_msg_dirs())
    with Reader(tmp_path / "rec") as reader:
        maps = [ts.deserialize_cdr(raw, conn.msgtype) for conn, _, raw in reader.messages()]
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in maps]
    assert sorted(stamps) == sorted(expected)          # one label map per frame, with the frame's stamp
    assert all(m.labels.encoding == "mono8" and (m.labels.width, m.labels.height) == (304, 256) for m in maps)
    assert sum(m.coverage > 0.05 for m in maps) >= 0.8 * len(maps)
    mcap = [m.ros_msg for m in read_ros2_messages(str(next((tmp_path / "rec").glob("*.mcap"))))]
    assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in mcap] == stamps
    assert [bytes(m.labels.data) for m in mcap] == [bytes(m.labels.data) for m in maps]
