"""image_relay as a real process: an image comes back pixel for pixel, a bad one is dropped and counted."""

import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from node_process import NodeProcess
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import Image

from dels3d_ros.launch.processes import stop
from dels3d_ros.nodes import conversions as conv

pytestmark = pytest.mark.graph


def test_image_relay_returns_each_image_unchanged_and_drops_a_bad_one():
    rclpy.init()
    relay = NodeProcess("image_relay", {})
    node = rclpy.create_node("relay_test")
    out, diag = [], []
    pub = node.create_publisher(Image, "/camera/image_raw", 10)
    node.create_subscription(Image, "/dels3d/image_relay", out.append, 10)
    node.create_subscription(DiagnosticArray, "/diagnostics", diag.append, 10)
    ex = SingleThreadedExecutor()
    ex.add_node(node)

    def spin_until(cond, timeout=20.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not cond():
            ex.spin_once(timeout_sec=0.05)
        return cond()

    try:
        assert spin_until(lambda: pub.get_subscription_count() > 0 and node.count_publishers("/dels3d/image_relay")
                          > 0), relay.output
        pixels = np.random.default_rng(0).integers(0, 256, (512, 608, 3), dtype=np.uint8)
        bad = conv.image_to_msg(pixels, "rgb8", conv.header(conv.Time(sec=1), "camera_optical"))
        bad.step = 10                                         # rows shorter than the width says
        pub.publish(bad)
        pub.publish(conv.image_to_msg(pixels, "rgb8", conv.header(conv.Time(sec=2), "camera_optical")))
        assert spin_until(lambda: len(out) >= 1), relay.output
        assert [m.header.stamp.sec for m in out] == [2]
        assert np.array_equal(conv.msg_to_image(out[0]), pixels)

        def dropped():
            return any(kv.key == "dropped" and int(kv.value) == 1 for a in diag for s in a.status
                       if s.name == "image_relay: relay" for kv in s.values)
        assert spin_until(dropped, 5.0) and relay.p.poll() is None
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown()
        stop(relay.p)
