"""The vehicle's frames for the nodes that take its poses and twist (the renderer, pose_gru): base_link and the
camera's mounting on it, declared once (no tf2 on this platform), and /vehicle/twist as the camera's own."""

from __future__ import annotations

from geometry_msgs.msg import TwistWithCovarianceStamped

from ..core.mounting import IDENTITY, Mounting
from ..core.stamps import stamp_ns
from . import conversions as conv
from .runner import Param, StartupError

VEHICLE_PARAMS = (
    Param("base_frame", "base_link", "the vehicle's frame (REP-105): /gnss_imu/pose is its pose in map, and "
          "so is /dels3d/pose/refined"),
    Param("camera_in_base_link", list(IDENTITY),
          "the camera optical frame's pose in base_frame, [x, y, z, qx, qy, qz, qw] (m), as robot_state_publisher "
          "puts it on /tf_static; identity: the vehicle's poses are the camera's (SynthTown's drives)"),
    Param("odometry_frame", "camera_optical", "the frame /vehicle/twist is given in: base_frame (moved to the "
          "camera by camera_in_base_link) or the camera's own; twists in another are dropped"),
)


def mounting_of(params: dict) -> Mounting:
    """camera_in_base_link; StartupError naming it when it is not a pose."""
    try:
        return Mounting.from_list(params["camera_in_base_link"])
    except ValueError as e:
        raise StartupError(f"parameter camera_in_base_link: {e}") from None


class OdometryInput:
    """Decodes a TwistWithCovarianceStamped into (stamp s, linear, angular) of the camera; ValueError says why not."""

    def __init__(self, params: dict) -> None:
        self.frame = str(params["odometry_frame"])
        self.mounting = mounting_of(params) if self.frame == params["base_frame"] else Mounting()

    def __call__(self, msg: TwistWithCovarianceStamped) -> tuple[float, object, object]:
        linear, angular = conv.msg_to_twist(msg, self.frame)
        return (stamp_ns(msg.header.stamp) * 1e-9, *self.mounting.camera_twist(linear, angular))
