"""pose_gru as a real process: stamps that go backwards (a replay started again, a clock jump) restart the GRU,
each counted in /diagnostics, and every pose still gets its refined pose."""

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from node_process import NodeProcess, spin_until
from rclpy.executors import SingleThreadedExecutor

from dels3d_ros.cli.processes import stop
from dels3d_ros.nodes import conversions as conv


def test_stamps_going_backwards_restart_the_gru_each_counted_and_every_pose_is_answered():
    rclpy.init()
    node = rclpy.create_node("gru_stamps_test")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    got, diag = set(), []
    node.create_subscription(PoseWithCovarianceStamped, "/dels3d/pose/refined",
                             lambda m: got.add(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec), 100)
    node.create_subscription(DiagnosticArray, "/diagnostics", diag.append, 10)
    pub = node.create_publisher(PoseWithCovarianceStamped, "/dels3d/pose/cnn", 100)
    gru = NodeProcess("pose_gru", {})

    def send(stamp_ns: int, x: float) -> None:
        msg = PoseWithCovarianceStamped(header=conv.header(conv.Time(sec=stamp_ns // 10**9,
                                                                     nanosec=stamp_ns % 10**9), "map"))
        msg.pose.pose.position.x = x
        msg.pose.pose.orientation.w = 1.0
        pub.publish(msg)

    def resets() -> int:
        vals = [{kv.key: kv.value for kv in s.values} for arr in diag for s in arr.status
                if s.name == "pose_gru: pose_gru"]
        return int(vals[-1].get("resets", 0)) if vals else 0

    try:
        # warm-up poses 0.1 s apart until one is answered (a repeated stamp would itself be a step back)
        warm = [10**9 + k * 10**8 for k in range(60)]
        assert any((send(s, 0.0), spin_until(ex, lambda: bool(got), 0.5))[1] for s in warm), gru.output
        spin_until(ex, lambda: bool(diag), 3)          # the diagnostics before this drive
        before = resets()
        # four runs of 10 poses 0.1 s apart, each run starting earlier than the last ended
        stamps = [(100 - 2 * run) * 10**9 + k * 10**8 for run in range(4) for k in range(10)]
        for k, stamp in enumerate(stamps):
            send(stamp, 0.5 * (k % 10))
            spin_until(ex, lambda: False, 0.02)
        assert spin_until(ex, lambda: set(stamps) <= got, 10), len(set(stamps) - got)
        # the warm-up -> the first run is a gap (one reset), then three steps back
        assert spin_until(ex, lambda: resets() - before == 4, 5), (resets(), before)
        assert gru.p.poll() is None and "Traceback" not in gru.output
    finally:
        stop(gru.p)
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def test_with_a_camera_mounting_the_refined_pose_is_base_link_s_and_the_camera_s_has_its_own_topic():
    import numpy as np
    from scipy.spatial.transform import Rotation

    from dels3d_ros.core.geometry import Pose
    from dels3d_ros.core.mounting import Mounting

    # the camera 1.6 m ahead of base_link and 1.4 m above, facing forward, pitched 3 deg down
    optical = Rotation.from_euler("y", 3, degrees=True) * Rotation.from_matrix([[0, 0, 1], [-1, 0, 0], [0, -1, 0]])
    mounting = Mounting.from_list([1.6, 0.0, 1.4, *optical.as_quat()])
    rclpy.init()
    node = rclpy.create_node("gru_frames_test")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    got: dict[str, dict[int, PoseWithCovarianceStamped]] = {"base": {}, "camera": {}}
    for key, topic in (("base", "/dels3d/pose/refined"), ("camera", "/dels3d/pose/refined_camera")):
        node.create_subscription(PoseWithCovarianceStamped, topic, lambda m, k=key: got[k].setdefault(
            m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m), 100)
    pub = node.create_publisher(PoseWithCovarianceStamped, "/dels3d/pose/cnn", 100)
    gru = NodeProcess("pose_gru", {"camera_in_base_link": [float(v) for v in (1.6, 0.0, 1.4, *optical.as_quat())]})
    cov = np.diag([0.5, 0.5, 0.5, 1e-3, 1e-3, 1e-3])
    try:
        for k in range(80):
            camera = mounting.camera_pose(Pose.from_euler(0.0, 0.0, 0.05 * k, [2.0 * k, 0.1 * k, 0.0]))
            stamp = 10**9 + k * 10**8
            pub.publish(conv.pose_with_covariance_to_msg(camera, cov, conv.header(
                conv.Time(sec=stamp // 10**9, nanosec=stamp % 10**9), "map")))
            if spin_until(ex, lambda s=stamp: s in got["base"] and s in got["camera"], 0.3) and len(got["base"]) > 5:
                break
        both = sorted(set(got["base"]) & set(got["camera"]))
        assert both, gru.output
        for s in both:
            cam, base = got["camera"][s].pose, got["base"][s].pose
            expected = mounting.base_pose(conv.msg_to_pose(cam.pose))
            np.testing.assert_allclose(conv.msg_to_pose(base.pose).t, expected.t, atol=1e-6)
            assert abs(np.dot(conv.msg_to_pose(base.pose).q, expected.q)) == pytest.approx(1.0, abs=1e-9)
            cam_cov = np.array(cam.covariance).reshape(6, 6)
            np.testing.assert_allclose(np.array(base.covariance).reshape(6, 6),
                                       mounting.base_covariance(conv.msg_to_pose(cam.pose), cam_cov), atol=1e-9)
            # base_link sits 1.6 m behind and 1.4 m below the camera, whatever the GRU made of the pose
            assert np.linalg.norm(conv.msg_to_pose(cam.pose).t - expected.t) == pytest.approx(np.hypot(1.6, 1.4))
    finally:
        stop(gru.p)
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
