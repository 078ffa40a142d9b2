"""pose_gru as a real process: stamps that go backwards (a replay started again, a clock jump) restart the GRU,
each counted in /diagnostics, and every pose still gets its refined pose."""

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from node_process import NodeProcess, spin_until
from rclpy.executors import SingleThreadedExecutor

from dels3d_ros.core.stamps import stamp_ns
from dels3d_ros.launch.processes import stop
from dels3d_ros.nodes import conversions as conv

pytestmark = pytest.mark.graph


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


def test_with_a_camera_mounting_the_refined_pose_is_base_link_s_on_its_topic_and_on_tf():
    import numpy as np
    from scipy.spatial.transform import Rotation
    from tf2_msgs.msg import TFMessage

    from dels3d_ros.core.geometry import Pose
    from dels3d_ros.core.localization.mounting import Mounting
    from dels3d_ros.nodes.qos import LATCHED
    transform_msg, transform_pose = conv.transform_msg, conv.transform_pose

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
    tf: dict[tuple[str, str], dict[int, Pose]] = {}
    static: list = []

    def keep_tf(msg):
        for t in msg.transforms:
            tf.setdefault((t.header.frame_id, t.child_frame_id), {})[stamp_ns(t.header.stamp)] = transform_pose(t)
    node.create_subscription(TFMessage, "/tf", keep_tf, 100)
    node.create_subscription(TFMessage, "/tf_static", lambda m: static.extend(m.transforms), LATCHED)
    pub = node.create_publisher(PoseWithCovarianceStamped, "/dels3d/pose/cnn", 100)
    tf_pub = node.create_publisher(TFMessage, "/tf", 100)
    gru = NodeProcess("pose_gru", {"camera_in_base_link": [float(v) for v in (1.6, 0.0, 1.4, *optical.as_quat())]})
    cov = np.diag([0.5, 0.5, 0.5, 1e-3, 1e-3, 1e-3])

    def odom_base(k: int) -> Pose:       # a wheel odometry that drifted 3 m and 2 deg from the map
        return Pose.from_euler(0.0, 0.0, 0.05 * k + 0.035, [2.0 * k + 3.0, 0.1 * k, 0.0])

    def drive(ks, with_odometry: bool) -> list[int]:
        sent = []
        for k in ks:
            camera = mounting.camera_pose(Pose.from_euler(0.0, 0.0, 0.05 * k, [2.0 * k, 0.1 * k, 0.0]))
            stamp = 10**9 + k * 10**8
            time_msg = conv.Time(sec=stamp // 10**9, nanosec=stamp % 10**9)
            if with_odometry:
                tf_pub.publish(TFMessage(transforms=[transform_msg(odom_base(k), time_msg, "odom", "base_link")]))
                spin_until(ex, lambda: False, 0.05)
            pub.publish(conv.pose_with_covariance_to_msg(camera, cov, conv.header(time_msg, "map")))
            sent.append(stamp)
            if spin_until(ex, lambda s=stamp: s in got["base"] and s in got["camera"], 0.3) and len(sent) > 8:
                break
        return sent
    try:
        alone = drive(range(80), with_odometry=False)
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
        # no odometry on /tf: the refined pose goes out as map -> base_link; the mounting on /tf_static
        answered = [s for s in alone if s in got["base"]]
        assert spin_until(ex, lambda: all(s in tf.get(("map", "base_link"), {}) for s in answered), 5), list(tf)
        for s in answered:
            np.testing.assert_allclose(tf["map", "base_link"][s].t, conv.msg_to_pose(got["base"][s].pose.pose).t,
                                       atol=1e-6)
        assert spin_until(ex, lambda: bool(static), 5)
        (mount,) = static
        assert (mount.header.frame_id, mount.child_frame_id) == ("base_link", "camera_optical")
        np.testing.assert_allclose(transform_pose(mount).t, [1.6, 0.0, 1.4])
        # odom -> base_link on /tf: the refined pose goes out as map -> odom, map -> odom -> base_link = refined
        with_odometry = drive(range(100, 180), with_odometry=True)
        answered = [s for s in with_odometry if s in got["base"]]
        assert spin_until(ex, lambda: any(s in tf.get(("map", "odom"), {}) for s in answered), 5), list(tf)
        for s in (s for s in answered if s in tf.get(("map", "odom"), {})):
            k = (s - 10**9) // 10**8
            composed = tf["map", "odom"][s] @ odom_base(k)
            np.testing.assert_allclose(composed.t, conv.msg_to_pose(got["base"][s].pose.pose).t, atol=1e-6)
        # a /tf_static mounting that contradicts the parameter is refused, counted, and the parameter's kept
        other = node.create_publisher(TFMessage, "/tf_static", LATCHED)
        other.publish(TFMessage(transforms=[transform_msg(Pose.from_euler(0, 0, 0, [0.5, 0, 1.0]), conv.Time(),
                                                          "base_link", "camera_optical")]))
        assert gru.wait_for("contradicts camera_in_base_link", 10), gru.output
        later = drive(range(200, 280), with_odometry=False)
        s = next(s for s in later if s in got["base"])
        cam = conv.msg_to_pose(got["camera"][s].pose.pose)
        assert np.linalg.norm(cam.t - conv.msg_to_pose(got["base"][s].pose.pose).t) == pytest.approx(np.hypot(1.6, 1.4))
        # set_pose (base_link's pose, as a user gives it): the refined pose is it, in both frames, and the GRU
        # starts again there; a pose in another frame is refused with the reason
        from dels3d_msgs.srv import SetPose

        client = node.create_client(SetPose, "/dels3d/set_pose")
        assert client.wait_for_service(timeout_sec=10)

        def set_pose(pose: Pose, frame: str, sec: int):
            request = SetPose.Request(pose=conv.pose_with_covariance_to_msg(pose, cov, conv.header(conv.Time(sec=sec),
                                                                                                     frame)))
            future = client.call_async(request)
            assert spin_until(ex, future.done, 10)
            return future.result()
        there = Pose.from_euler(0.0, 0.0, 1.0, [500.0, -20.0, 0.5])
        refused = set_pose(there, "utm", 50)
        assert not refused.success and "frame 'utm', not the map's 'map'" in refused.message, refused
        answer = set_pose(there, "map", 50)
        assert answer.success, answer.message
        assert spin_until(ex, lambda: 50 * 10**9 in got["base"] and 50 * 10**9 in got["camera"], 5)
        base = got["base"][50 * 10**9].pose
        np.testing.assert_allclose(conv.msg_to_pose(base.pose).t, there.t, atol=1e-9)
        np.testing.assert_allclose(np.array(base.covariance).reshape(6, 6), cov, atol=1e-9)
        np.testing.assert_allclose(conv.msg_to_pose(got["camera"][50 * 10**9].pose.pose).t,
                                   mounting.camera_pose(there).t, atol=1e-9)
        assert gru.wait_for("set_pose: tracking from [500.0, -20.0, 0.5]", 5), gru.output
    finally:
        stop(gru.p)
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def test_a_device_that_is_not_there_stops_the_node_at_configure_with_a_clear_error():
    import torch

    if torch.cuda.is_available():
        pytest.skip("checks a machine without CUDA")
    gru = NodeProcess("pose_gru", {"device": "cuda"})
    assert gru.p.wait(60) == 2, gru.output
    assert "device 'cuda': torch" in gru.output and "sees no CUDA device" in gru.output
    assert "Traceback" not in gru.output
