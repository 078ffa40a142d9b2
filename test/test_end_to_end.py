"""A tiny SynthTown drive replayed through map_server + renderer over real DDS, and recorded."""

import signal

import pytest
import rclpy
from mcap_ros2.reader import read_ros2_messages
from node_process import NodeProcess, PosePlayer, spin_until
from rclpy.executors import SingleThreadedExecutor
from rosbags.rosbag2 import Reader

from dels3d_ros.cli.processes import stop
from dels3d_ros.core.bags import BagSource, typestore_with
from dels3d_ros.core.datasets.format import Dataset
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
    node = PosePlayer()
    ex = SingleThreadedExecutor()
    ex.add_node(node)

    def recorded():
        vals = [{kv.key: kv.value for kv in s.values} for arr in node.diag for s in arr.status
                if s.name == "recorder: recording"]
        return int(vals[-1].get("/dels3d/render/coarse", 0)) if vals else 0

    try:
        assert rec.wait_for("recording /dels3d/render/coarse"), rec.output
        # the recorder's subscription is matched with the renderer's publisher once it writes a label map
        ds = Dataset.load(tiny_dataset)
        first = ds.rounds[ds.split("test")[0]].poses[0]
        for warmup in range(1, 61):
            node.send(ds, first, warmup)
            if spin_until(ex, lambda: recorded() > 0, 1.5):
                break
        assert recorded() > 0, rec.output + renderer.output
        play = NodeProcess("bag_replay", {"bag_path": str(drive_bag), "rate": 2.0, "wait_for_subscribers": 1,
                                          "topics": '["/camera/camera_info", "/gnss_imu/pose"]'})
        assert play.p.wait(120) == 0, play.output
        expected = {m.log_time_ns for m in BagSource(drive_bag).messages(["/gnss_imu/pose"])}
        # the last label maps are in flight: this process has them all, and the recorder's count settles
        assert spin_until(ex, lambda: set(node.out) >= expected, 30), (len(node.out), len(expected))
        settled = recorded()
        while spin_until(ex, lambda n=settled: recorded() > n, 3.0):
            settled = recorded()
    finally:
        rec.p.send_signal(signal.SIGTERM)
        rec.p.wait(30)
        for proc in (renderer, server):
            stop(proc.p)
        ex.shutdown()
        node.destroy_node()
    assert rec.p.returncode == 0, rec.output
    ts = typestore_with(interface_msg_dirs())
    with Reader(tmp_path / "rec") as reader:
        maps = [ts.deserialize_cdr(raw, conn.msgtype) for conn, _, raw in reader.messages()]
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in maps]
    drive = [s for s in stamps if s in expected]
    assert sorted(drive) == sorted(expected)          # one label map per frame, with the frame's stamp
    assert all(s <= warmup for s in stamps if s not in expected)
    maps = [m for m, s in zip(maps, stamps, strict=True) if s in expected]
    assert all(m.labels.encoding == "mono8" and (m.labels.width, m.labels.height) == (152, 128) for m in maps)
    assert sum(m.coverage > 0.05 for m in maps) >= 0.8 * len(maps)
    mcap = [m.ros_msg for m in read_ros2_messages(str(next((tmp_path / "rec").glob("*.mcap"))))]
    assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in mcap] == stamps
    assert [bytes(m.labels.data) for m in mcap if m.header.stamp.sec * 10**9 + m.header.stamp.nanosec in expected] \
        == [bytes(m.labels.data) for m in maps]
