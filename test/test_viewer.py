"""The viewer serves the graph over the Foxglove WebSocket protocol: a WebSocket client (as the Foxglove
app is) sees the topics advertised with their ros2msg schemas, subscribes, and receives the messages."""

import json
import re
import struct
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from dels3d_msgs.msg import LabelMap
from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
from node_process import NodeProcess, spin_until
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Image
from tf2_msgs.msg import TFMessage
from websockets.sync.client import connect

from dels3d_ros.core.labels import DEFAULT_TABLE
from dels3d_ros.launch.processes import stop
from dels3d_ros.nodes import conversions as conv
from dels3d_ros.nodes.qos import LATCHED

pytestmark = pytest.mark.graph


@pytest.fixture
def ros():
    rclpy.init()
    yield
    rclpy.shutdown()


def _advertised(ws, topics, timeout=20.0):
    """Channel id by topic, from the server's advertise messages, once it has advertised all of `topics`."""
    channels, deadline = {}, time.monotonic() + timeout
    while not set(topics) <= set(channels) and time.monotonic() < deadline:
        msg = ws.recv(timeout=max(0.1, deadline - time.monotonic()))
        if isinstance(msg, str) and json.loads(msg).get("op") == "advertise":
            channels.update({c["topic"]: c for c in json.loads(msg)["channels"]})
    return channels


def test_a_websocket_client_subscribes_to_the_refined_pose_and_a_colourised_label_map(ros):
    viewer = NodeProcess("viewer", {"port": 0})
    node = rclpy.create_node("viewer_test")
    pose_pub = node.create_publisher(PoseWithCovarianceStamped, "/dels3d/pose/refined", 10)
    map_pub = node.create_publisher(LabelMap, "/dels3d/render/coarse", 10)
    # the mounting, latched as robot_state_publisher sends it: Foxglove's 3D panel draws the frames from it
    tf_pub = node.create_publisher(TFMessage, "/tf_static", LATCHED)
    mount = TransformStamped(header=conv.header(conv.Time(sec=0), "base_link"), child_frame_id="camera_optical")
    mount.transform.translation.x = 1.6
    tf_pub.publish(TFMessage(transforms=[mount]))
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    try:
        assert viewer.wait_for("serving on ws://"), viewer.output
        port = int(re.search(r"serving on ws://[\d.]+:(\d+)", viewer.output).group(1))
        pose = PoseWithCovarianceStamped(header=conv.header(conv.Time(sec=7, nanosec=5), "map"))
        pose.pose.pose.position.x = 12.5
        labels = np.arange(12, dtype=np.uint8).reshape(3, 4)
        label_map = LabelMap(header=pose.header, labels=conv.image_to_msg(labels, "mono8", pose.header))
        with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
            assert json.loads(ws.recv(timeout=10))["op"] == "serverInfo"
            # the viewer advertises a topic once it has subscribed to it
            assert spin_until(ex, lambda: pose_pub.get_subscription_count() > 0
                              and map_pub.get_subscription_count() > 0, 20), viewer.output
            channels = _advertised(ws, ["/dels3d/pose/refined", "/dels3d/render/coarse/color", "/tf_static"])
            assert channels["/tf_static"]["schemaName"] == "tf2_msgs/msg/TFMessage", channels["/tf_static"]
            assert channels["/dels3d/pose/refined"]["encoding"] == "cdr", channels
            assert channels["/dels3d/pose/refined"]["schemaName"] == "geometry_msgs/msg/PoseWithCovarianceStamped"
            assert "float64[36] covariance" in channels["/dels3d/pose/refined"]["schema"]
            # /tf_static went out once, before the client subscribed: latched, the viewer sends it again
            subs = {1: "/dels3d/pose/refined", 2: "/dels3d/render/coarse/color", 3: "/tf_static"}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": k, "channelId": channels[t]["id"]} for k, t in subs.items()]}))
            got = {}
            for _ in range(200):
                pose_pub.publish(pose)
                map_pub.publish(label_map)
                ex.spin_once(timeout_sec=0.05)
                try:
                    msg = ws.recv(timeout=0.1)
                except TimeoutError:
                    continue
                if isinstance(msg, bytes) and msg[0] == 1:          # opcode 1: a message data frame
                    sub_id, _log_time = struct.unpack_from("<IQ", msg, 1)
                    got[subs[sub_id]] = msg[13:]
                if len(got) == len(subs):
                    break
    finally:
        ex.shutdown()
        node.destroy_node()
        stop(viewer.p)
    assert set(got) == set(subs.values()), (got.keys(), viewer.output)
    received = deserialize_message(got["/dels3d/pose/refined"], PoseWithCovarianceStamped)
    assert received.pose.pose.position.x == 12.5 and received.header.stamp.sec == 7
    color = deserialize_message(got["/dels3d/render/coarse/color"], Image)
    assert color.encoding == "rgb8" and (color.height, color.width) == (3, 4)
    assert deserialize_message(got["/tf_static"], TFMessage).transforms[0].transform.translation.x == 1.6
    np.testing.assert_array_equal(conv.msg_to_image(color), DEFAULT_TABLE.colorize(labels))


def _leaves(tree) -> list[str]:
    return [tree] if isinstance(tree, str) else _leaves(tree["first"]) + _leaves(tree["second"])


def test_the_shipped_layout_shows_only_topics_the_viewer_serves_and_every_panel_it_configures():
    from cli_in_process import dels3d

    from dels3d_ros.nodes.viewer import DEFAULT_TOPICS

    run = dels3d("view", "--layout")
    assert run.returncode == 0, run.stderr
    layout = json.loads(Path(run.stdout.strip()).read_text())
    assert sorted(_leaves(layout["layout"])) == sorted(layout["configById"])
    named = set()
    for panel, config in layout["configById"].items():
        kind = panel.split("!")[0]
        if kind == "3D":
            named |= set(config["topics"])
        elif kind == "Image":
            named.add(config["imageMode"]["imageTopic"])
        elif kind == "Plot":
            named |= {p["value"].split(".")[0] for p in config["paths"]}
        elif kind == "DiagnosticSummary":
            named.add(config["topicToRender"])
        else:
            raise AssertionError(f"a panel this test does not read: {panel}")
    # the renderer's two label maps (dels3d_msgs/LabelMap) are served colourised too, on <topic>/color
    served = set(DEFAULT_TOPICS) | {"/dels3d/render/coarse/color", "/dels3d/render/refined/color"}
    assert named <= served, named - served
    assert {"/camera/image_raw", "/dels3d/pose/refined", "/dels3d/map/points", "/diagnostics"} <= named
