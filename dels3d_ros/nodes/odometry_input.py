"""The vehicle's frames for the nodes that take its poses and twist (the renderer, pose_gru): base_link and the
camera's mounting on it (the parameter, or robot_state_publisher's /tf_static when the parameter is left at its
identity default), declared once (no tf2 on this platform), and /vehicle/twist as the camera's own."""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import TwistWithCovarianceStamped
from tf2_msgs.msg import TFMessage

from ..core.localization.mounting import IDENTITY, Mounting
from ..core.stamps import stamp_ns
from . import conversions as conv
from .qos import LATCHED
from .runner import Param, StartupError

VEHICLE_PARAMS = (
    Param("base_frame", "base_link", "the vehicle's frame (REP-105): /gnss_imu/pose is its pose in map, and "
          "so is /dels3d/pose/refined"),
    Param("camera_frame", "camera_optical", "the camera optical frame: base_frame's child on /tf_static"),
    Param("camera_in_base_link", list(IDENTITY),
          "the camera optical frame's pose in base_frame, [x, y, z, qx, qy, qz, qw] (m); left at identity, it "
          "comes from /tf_static (base_frame -> camera_frame, as robot_state_publisher puts it), and stays "
          "identity without one: the vehicle's poses are the camera's (SynthTown's drives)"),
)
SAME_MOUNTING_M, SAME_MOUNTING_RAD = 0.01, 0.002      # a /tf_static mounting this close agrees with the parameter


class MountingSource:
    """Where the camera sits: the parameter's mounting, or the latest /tf_static one when the parameter is unset.
    A /tf_static mounting that contradicts a set parameter goes to drop(why). Without a node (an offline
    evaluation), the parameter's alone."""

    def __init__(self, node, params: dict, drop=None) -> None:
        try:
            self.mounting = Mounting.from_list(params["camera_in_base_link"])
        except ValueError as e:
            raise StartupError(f"parameter camera_in_base_link: {e}") from None
        self.from_parameter = not self.mounting.is_identity
        self.from_tf_static = False
        self.frames = (params["base_frame"], params["camera_frame"])
        self.drop = drop
        if node is not None:
            node.create_subscription(TFMessage, "/tf_static", self.on_tf_static, LATCHED)

    def on_tf_static(self, msg: TFMessage) -> None:
        for t in msg.transforms:
            if (t.header.frame_id, t.child_frame_id) != self.frames:
                continue
            try:
                pose = conv.transform_pose(t)
            except ValueError as e:
                return self.drop(f"/tf_static {' -> '.join(self.frames)} dropped: {e}")
            given = Mounting(pose.t, pose.rotation)
            if not self.from_parameter:
                self.mounting, self.from_tf_static = given, True
            elif (np.linalg.norm(given.position - self.mounting.position) > SAME_MOUNTING_M
                  or (given.rotation * self.mounting.rotation.inv()).magnitude() > SAME_MOUNTING_RAD):
                self.drop(f"/tf_static {' -> '.join(self.frames)} at {np.round(given.position, 3).tolist()} "
                          f"contradicts camera_in_base_link {np.round(self.mounting.position, 3).tolist()}: "
                          "the parameter's is kept")


    @property
    def source(self) -> str:
        """Where the mounting in use came from, for /diagnostics and the logs."""
        if self.from_parameter:
            return "camera_in_base_link"
        if self.from_tf_static:
            return "/tf_static"
        return (f"none: camera_in_base_link unset and no /tf_static {' -> '.join(self.frames)}; the GPS/IMU "
                "poses are taken as the camera's")


class OdometryInput:
    """Decodes a TwistWithCovarianceStamped, base_frame's (moved by the mounting) or the camera's own, into
    (stamp s, linear, angular) of the camera; ValueError says why not."""

    def __init__(self, params: dict, mounting: MountingSource) -> None:
        self.base_frame, self.camera_frame = params["base_frame"], params["camera_frame"]
        self.mounting = mounting

    def __call__(self, msg: TwistWithCovarianceStamped) -> tuple[float, object, object]:
        linear, angular = conv.msg_to_twist(msg, (self.base_frame, self.camera_frame))
        if msg.header.frame_id == self.base_frame:
            linear, angular = self.mounting.mounting.camera_twist(linear, angular)
        return (stamp_ns(msg.header.stamp) * 1e-9, linear, angular)
