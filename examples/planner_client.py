#!/usr/bin/env python3
"""A planner-side consumer of the stack: subscribes to /dels3d/pose/refined and uses the pose and its
covariance, flagging frames whose 2-sigma lateral bound is wider than half a lane (a planner would then
slow down or widen its margins). Plain rclpy, nothing of dels3d imported: copy it into your own package.

    python examples/planner_client.py --ros-args -p lane_half_width:=1.75
"""

import json
import math
import sys

import rclpy
from geometry_msgs.msg import PoseWithCovarianceStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# The stack publishes the refined pose reliable and volatile; a planner keeps only the newest few, and must
# not ask for transient-local (it would not match the publisher).
REFINED_POSE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)


def yaw_of(q) -> float:
    """Heading (rad) of a geometry_msgs Quaternion about the map's z axis."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def lateral_sigma(msg: PoseWithCovarianceStamped) -> float:
    """Standard deviation (m) of the position across the heading: n^T Sigma_xy n with n the left normal."""
    c = msg.pose.covariance             # row-major 6 x 6: x, y, z, rotation about x, y, z
    yaw = yaw_of(msg.pose.pose.orientation)
    nx, ny = -math.sin(yaw), math.cos(yaw)
    return math.sqrt(max(0.0, nx * nx * c[0] + 2.0 * nx * ny * c[1] + ny * ny * c[7]))


class PlannerClient(Node):
    def __init__(self) -> None:
        super().__init__("planner_client")
        self.half_width = self.declare_parameter(
            "lane_half_width", 1.75, ParameterDescriptor(description="m; a 2-sigma lateral bound wider than this "
                                                         "is flagged")).value
        self.received = 0
        self.stamps: set[tuple[int, int]] = set()
        self.flagged = 0
        self.create_subscription(PoseWithCovarianceStamped, "/dels3d/pose/refined", self.on_pose, REFINED_POSE_QOS)
        self.get_logger().info("listening on /dels3d/pose/refined")

    def on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        self.received += 1
        self.stamps.add((msg.header.stamp.sec, msg.header.stamp.nanosec))
        bound = 2.0 * lateral_sigma(msg)
        if bound > self.half_width:
            self.flagged += 1
            self.get_logger().warning(f"2-sigma lateral bound {bound:.2f} m exceeds the lane's half width "
                                      f"{self.half_width:.2f} m: widen the margins",
                                      throttle_duration_sec=2.0)

    def summary(self) -> dict:
        return {"planner_client": "summary", "received": self.received, "unique_stamps": len(self.stamps),
                "flagged": self.flagged, "lane_half_width": self.half_width}


def main() -> int:
    rclpy.init(args=sys.argv)
    node = PlannerClient()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        print(json.dumps(node.summary()), flush=True)      # after Ctrl-C /rosout is gone: plain print
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
