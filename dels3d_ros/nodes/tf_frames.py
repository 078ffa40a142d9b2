"""/tf and /tf_static as nav2 and Autoware expect them, without tf2 (not on this platform; tf2_msgs is built
into the venv by `make setup`): pose_gru's refined pose goes out as map -> odom when a wheel-odometry node
gives odom -> base_link on /tf (the AMCL convention: odometry stays smooth, the map correction jumps), else
as map -> base_link; the camera's mounting goes on /tf_static as base_link -> camera."""

from __future__ import annotations

import numpy as np
from tf2_msgs.msg import TFMessage

from ..core.geometry import Pose
from ..core.localization.pose_track import PoseTrack, TrackLimits
from ..core.stamps import stamp_ns
from . import conversions as conv
from .odometry_input import MountingSource
from .qos import DEEP, LATCHED
from .runner import Param

TF_PARAMS = (
    Param("publish_tf", True, "publish the refined pose on /tf (map -> odom when odom -> base_link comes on /tf, "
          "else map -> base_link) and a camera_in_base_link parameter on /tf_static (base_link -> camera_frame)"),
    Param("odom_frame", "odom", "the odometry frame of odom -> base_link on /tf (REP-105)"),
)


class TfPublisher:
    """pose_gru's /tf and /tf_static; `mode` says which transform the refined pose went out as."""

    def __init__(self, node, params: dict, mount: MountingSource, map_frame: str, drop) -> None:
        self.drop = drop              # drop(why): a bad odom -> base_link transform
        self.map_frame, self.base_frame, self.odom_frame = map_frame, params["base_frame"], params["odom_frame"]
        self.odom = PoseTrack(TrackLimits(max_gap_s=1.0, max_extrapolation_s=0.2))    # odom -> base_link
        self.mode = ""
        node.create_subscription(TFMessage, "/tf", self.on_tf, DEEP)
        self.pub = node.create_publisher(TFMessage, "/tf", DEEP)
        if mount.from_parameter:      # else robot_state_publisher (or nobody: SynthTown's identity) has it
            self.static_pub = node.create_publisher(TFMessage, "/tf_static", LATCHED)
            self.static_pub.publish(TFMessage(transforms=[conv.transform_msg(
                mount.mounting.pose, node.get_clock().now().to_msg(), self.base_frame, params["camera_frame"])]))

    def on_tf(self, msg: TFMessage) -> None:
        for t in msg.transforms:
            if t.header.frame_id == self.odom_frame and t.child_frame_id == self.base_frame:
                try:
                    self.odom.add(stamp_ns(t.header.stamp), conv.transform_pose(t), np.zeros((6, 6)))
                except ValueError as e:
                    self.drop(f"/tf {self.odom_frame} -> {self.base_frame} dropped: {e}")

    def publish(self, stamp, base: Pose) -> None:
        """base_link's refined pose at `stamp` as map -> odom (odom -> base_link known then) or map -> base_link."""
        odom_base = self.odom.at(stamp_ns(stamp))
        if odom_base is not None:
            t = conv.transform_msg(base @ odom_base.pose.inverse(), stamp, self.map_frame, self.odom_frame)
        else:
            t = conv.transform_msg(base, stamp, self.map_frame, self.base_frame)
        self.mode = f"{t.header.frame_id} -> {t.child_frame_id}"
        self.pub.publish(TFMessage(transforms=[t]))
