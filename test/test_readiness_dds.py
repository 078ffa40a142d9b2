"""Readiness over real DDS: the renderer says when the tiles around its first pose are in, flags the frames
it rendered before, and bag_replay waits for it before the drive starts."""


import pytest
import rclpy
from dels3d_msgs.msg import LabelMap
from geometry_msgs.msg import PoseWithCovarianceStamped
from node_process import EVERY_FRAME, NodeProcess, PosePlayer, spin_until
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Bool

from dels3d_ros.core.bags import BagSource
from dels3d_ros.core.datasets.format import Dataset
from dels3d_ros.launch.processes import stop
from dels3d_ros.nodes import conversions as conv
from dels3d_ros.nodes.qos import LATCHED

pytestmark = pytest.mark.graph


@pytest.fixture
def player():
    rclpy.init()
    node = PosePlayer()
    node.ready = []
    node.create_subscription(Bool, "/dels3d/render/ready", lambda m: node.ready.append(m.data), LATCHED)
    node.initial_pub = node.create_publisher(PoseWithCovarianceStamped, "/initialpose", 10)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    yield node, ex
    ex.shutdown()
    node.destroy_node()
    rclpy.shutdown()


def test_frames_rendered_before_their_tiles_are_flagged_and_ready_follows_the_initial_pose(player, tiny_dataset):
    node, ex = player
    ds = Dataset.load(tiny_dataset)
    r = ds.rounds[ds.split("test")[0]]
    renderer = NodeProcess("renderer", {})
    server = None
    try:
        assert spin_until(ex, lambda: node.ready == [False], 20), renderer.output
        assert spin_until(ex, lambda: node.pose_pub.get_subscription_count() > 0, 20)
        node.send(ds, r.poses[0], r.stamps_ns[0])           # no map_server yet: nothing to render from
        assert spin_until(ex, lambda: r.stamps_ns[0] in node.out, 10), renderer.output
        assert node.out[r.stamps_ns[0]].tiles_missing and node.out[r.stamps_ns[0]].coverage == 0.0
        server = NodeProcess("map_server", {"map_path": str(tiny_dataset / "map")})
        initial = PoseWithCovarianceStamped()
        initial.header = conv.header(frame_id="map")
        initial.pose.pose = conv.pose_to_msg(r.poses[5])

        def ready_after_initial_pose():
            node.initial_pub.publish(initial)
            return spin_until(ex, lambda: node.ready[-1:] == [True], 1.0)
        assert spin_until(ex, ready_after_initial_pose, 40), renderer.output + server.output
        assert renderer.wait_for("ready: ", 10), renderer.output
        node.send(ds, r.poses[5], r.stamps_ns[5])
        assert spin_until(ex, lambda: r.stamps_ns[5] in node.out, 10)
        m = node.out[r.stamps_ns[5]]
        assert not m.tiles_missing and m.coverage > 0.05
    finally:
        for proc in (renderer, server):
            if proc is not None:
                stop(proc.p)


def test_the_replay_waits_for_ready_and_every_frame_is_rendered_with_its_tiles(player, tiny_dataset, drive_bag):
    node, ex = player
    maps: dict[int, LabelMap] = {}
    sub = node.create_subscription(
        LabelMap, "/dels3d/render/coarse",
        lambda m: maps.setdefault(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m), 100)
    server = NodeProcess("map_server", {"map_path": str(tiny_dataset / "map")})
    renderer = NodeProcess("renderer", EVERY_FRAME)       # every frame, however late: each is counted
    play = None
    try:
        # ready says the renderer's tiles are in, not that this process's subscription is matched yet
        assert spin_until(ex, lambda: sub.get_publisher_count() > 0, 30), renderer.output
        play = NodeProcess("bag_replay", {"bag_path": str(drive_bag), "rate": 4.0, "wait_for_subscribers": 1,
                                          "wait_for_ready": "/dels3d/render/ready",
                                          "initial_pose_from": "/gnss_imu/pose",
                                          "topics": '["/camera/camera_info", "/gnss_imu/pose"]'})
        assert spin_until(ex, lambda: play.p.poll() is not None, 120), play.output
        assert play.p.returncode == 0, play.output + renderer.output
        expected = {m.log_time_ns for m in BagSource(drive_bag).messages(["/gnss_imu/pose"])}
        assert spin_until(ex, lambda: set(maps) >= expected, 10), (len(maps), len(expected))
        assert "/dels3d/render/ready is true: starting" in play.output
        assert not [s for s in expected if maps[s].tiles_missing], "a frame was rendered before its tiles"
    finally:
        for proc in (play, renderer, server):
            if proc is not None:
                stop(proc.p)


def test_a_ready_topic_that_never_comes_stops_the_replay_with_an_error_naming_it(drive_bag):
    play = NodeProcess("bag_replay", {"bag_path": str(drive_bag), "wait_for_ready": "/nobody/ready",
                                      "ready_timeout": 2.0})
    assert play.p.wait(60) == 1
    assert play.wait_for("gave up after 2.0 s", 5) and "/nobody/ready" in play.output, play.output
