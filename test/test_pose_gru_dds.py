"""pose_gru as a real process: stamps that go backwards (a replay started again, a clock jump) restart the GRU,
each counted in /diagnostics, and every pose still gets its refined pose."""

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
