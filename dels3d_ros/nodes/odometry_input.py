"""/vehicle/twist as the camera's own twist, for the two nodes that dead-reckon through GNSS outages (the
renderer and pose_gru): the frame checked and the camera's mounting applied (no tf2 on this platform)."""

from __future__ import annotations

from geometry_msgs.msg import TwistWithCovarianceStamped

from ..core.odometry import Mounting
from ..core.stamps import stamp_ns
from . import conversions as conv
from .runner import Param, StartupError

ODOMETRY_PARAMS = (
    Param("odometry_frame", "camera_optical", "the frame /vehicle/twist is given in; twists in another are "
          "dropped"),
    Param("camera_in_odometry_frame", [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
          "the camera's pose in odometry_frame, [x, y, z, qx, qy, qz, qw] (m; the camera optical frame's "
          "orientation): the twist is moved to the camera with it; identity when the twist is the camera's"),
)


class OdometryInput:
    """Decodes a TwistWithCovarianceStamped into (stamp s, linear, angular) of the camera; ValueError says why not."""

    def __init__(self, params: dict) -> None:
        self.frame = str(params["odometry_frame"])
        try:
            self.mounting = Mounting.from_list(params["camera_in_odometry_frame"])
        except ValueError as e:
            raise StartupError(f"parameter camera_in_odometry_frame: {e}") from None

    def __call__(self, msg: TwistWithCovarianceStamped) -> tuple[float, object, object]:
        linear, angular = conv.msg_to_twist(msg, self.frame)
        return (stamp_ns(msg.header.stamp) * 1e-9, *self.mounting.camera_twist(linear, angular))
