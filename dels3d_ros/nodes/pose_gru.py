"""pose_gru: the pose CNN's poses through the pose GRU, streaming with its state carried from frame to
frame (reset on a gap in time, a stamp going back, or a jump); the refined pose, with the covariance the
GRU predicts for it, goes out on /dels3d/pose/refined with the image's stamp: what a planner subscribes to.
While GPS/IMU is stale, the pose CNN's poses are fused with the odometry's dead reckoning instead
(core/localization/outage.OutageTracker; without odometry, the GRU's poses with a covariance grown by the outage)."""

from __future__ import annotations

import sys
import time
from collections import deque

import numpy as np
from dels3d_msgs.srv import SetPose
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistWithCovarianceStamped
from nav_msgs.msg import Path

from ..core.geometry import Pose
from ..core.localization.inference import PoseSmoother, StreamPolicy
from ..core.localization.odometry import OdometryNoise
from ..core.localization.outage import CoarsePoseSource, DeadReckoningFilter, OutageDrift, OutagePolicy, OutageTracker
from ..core.stamps import stamp_ns
from ..core.weights import WeightsError, weights_path
from . import conversions as conv
from .diagnostics import Diagnostics
from .managed import ManagedNode
from .odometry_input import VEHICLE_PARAMS, MountingSource, OdometryInput
from .qos import DEEP, LATCHED
from .runner import Param, StartupError, declare_params, run_node
from .shared_params import DEVICE, GNSS_TIMEOUT, THREADS
from .tf_frames import TF_PARAMS, TfPublisher

PARAMS = (
    Param("weights", "", "pose GRU weights (.safetensors); empty: the ones the package ships"),
    THREADS,
    DEVICE,
    Param("max_gap_s", 1.0, "a longer silence between poses restarts the GRU (s)", (0.01, 3600.0)),
    Param("max_jump_m", 15.0, "a pose this far (m) from the last estimate restarts the GRU", (0.1, 1e6)),
    Param("map_frame", "map", "the frame of the poses taken and published (the map's); others are dropped"),
    GNSS_TIMEOUT,
    Param("outage_drift_m_per_s", 0.0, "translation drift rate of map-only tracking (m/s): the covariance gets "
          "(rate x outage time)^2 per axis; `dels3d eval outage --calibrate` measures it", (0.0, 100.0)),
    Param("outage_drift_deg_per_s", 0.0, "rotation drift rate of map-only tracking (deg/s), as above",
          (0.0, 100.0)),
    *VEHICLE_PARAMS,
    *TF_PARAMS,
    Param("odometry_speed_error", 0.01, "wheel-speed scale error (fraction) the dead reckoning assumes", (0.0, 1.0)),
    Param("odometry_gyro_error_deg_per_s", 0.05, "gyro bias (deg/s per axis) the dead reckoning assumes",
          (0.0, 100.0)),
    Param("outage_cnn_inflation", 4.0, "in an outage with odometry and a GRU without it, the pose CNN's covariance "
          "is multiplied by this before it is fused with the dead reckoning (its errors are correlated while "
          "tracking)", (1.0, 1e6)),
    Param("path_length", 500, "refined poses kept on /dels3d/path/refined (nav_msgs/Path, latched, for viewers; "
                              "published while one subscribes); 0: not kept", (0, 100000)),
)


def with_defaults(p: dict) -> dict:
    """These parameters with the declared defaults for the ones they lack (a params file read offline)."""
    return {**{q.name: q.default for q in PARAMS}, **p}


def outage_tracker(p: dict, gru_takes_odometry: bool) -> OutageTracker:
    """The outage tracker these (complete) parameters describe for a GRU that does or does not take odometry: the
    node's and `dels3d eval outage --offline`'s."""
    noise = OdometryNoise(speed_scale_sigma=float(p["odometry_speed_error"]),
                          gyro_bias_sigma_deg_per_s=float(p["odometry_gyro_error_deg_per_s"]))
    return OutageTracker(OutageDrift(float(p["outage_drift_m_per_s"]), np.radians(float(p["outage_drift_deg_per_s"]))),
                         DeadReckoningFilter(noise), cnn_inflation=float(p["outage_cnn_inflation"]),
                         gru_takes_odometry=gru_takes_odometry)


class PoseGRUNode(ManagedNode):
    def __init__(self) -> None:
        super().__init__("pose_gru")
        self.params = declare_params(self, PARAMS)

    def configure(self) -> None:
        p = self.params
        path = weights_path(p["weights"], "pose_gru.safetensors")
        try:
            self.smoother = PoseSmoother(path, int(p["threads"]),
                                         StreamPolicy(float(p["max_gap_s"]), float(p["max_jump_m"])), str(p["device"]))
        except (WeightsError, ValueError) as e:
            raise StartupError(str(e)) from None
        self.diag = Diagnostics(self)
        self.stats = self.diag.group("pose_gru")
        # the vehicle's pose for planners (base_link, REP-105), the camera's for the renderer's refined label map
        self.pub = self.create_publisher(PoseWithCovarianceStamped, "/dels3d/pose/refined", DEEP)
        self.camera_pub = self.create_publisher(PoseWithCovarianceStamped, "/dels3d/pose/refined_camera", DEEP)
        self.mount = MountingSource(self, p, self._drop)
        self.tf = TfPublisher(self, p, self.mount, str(p["map_frame"]), self._drop) if p["publish_tf"] else None
        self.create_subscription(PoseWithCovarianceStamped, "/dels3d/pose/cnn", self.on_pose, DEEP)
        self.map_frame = str(p["map_frame"])
        # the GPS/IMU pose's age, for the covariance through an outage
        self.gnss = CoarsePoseSource(OutagePolicy(float(p["gnss_timeout_s"])))
        self.tracker = outage_tracker(p, self.smoother.uses_odometry)
        self.odometry_input = OdometryInput(p, self.mount)
        self.create_subscription(PoseWithCovarianceStamped, "/gnss_imu/pose",
                                 lambda m: self.gnss.on_gnss(stamp_ns(m.header.stamp) * 1e-9), 100)
        self.create_subscription(TwistWithCovarianceStamped, "/vehicle/twist", self.on_twist, DEEP)
        self.path = deque(maxlen=int(p["path_length"])) if p["path_length"] else None
        self.path_pub = self.create_publisher(Path, "/dels3d/path/refined", LATCHED) if self.path is not None else None
        self.last_stamp = None      # the last CNN pose's, for a set_pose stamped 0
        self.create_service(SetPose, "/dels3d/set_pose", self.on_set_pose)
        self.get_logger().info(f"pose GRU from {path}")

    def _drop(self, why: str) -> None:
        self.stats.drop(self.get_logger(), why)

    def on_twist(self, msg: TwistWithCovarianceStamped) -> None:
        try:
            self.tracker.odometry.add(*self.odometry_input(msg))
        except ValueError as e:
            self.stats.drop(self.get_logger(), f"odometry dropped: {e}")

    def _read_pose(self, msg: PoseWithCovarianceStamped) -> tuple[Pose, np.ndarray | None]:
        """The pose in the map's frame and its covariance (None: unknown); ValueError says why not."""
        if msg.header.frame_id not in (self.map_frame, ""):
            raise ValueError(f"frame {msg.header.frame_id!r}, not the map's {self.map_frame!r}")
        return conv.msg_to_pose(msg.pose.pose), conv.msg_to_covariance(msg.pose.covariance)

    def on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        t0 = time.perf_counter()
        try:
            pose, measured_cov = self._read_pose(msg)
        except ValueError as e:
            self.stats.drop(self.get_logger(), f"pose dropped: {e}")
            return
        stamp_s = stamp_ns(msg.header.stamp) * 1e-9
        self.last_stamp = msg.header.stamp
        refined, cov, reset = self.smoother.update(stamp_s, pose, self.tracker.odometry)
        in_outage = self.gnss.in_outage(stamp_s)
        refined, cov = self.tracker.step(stamp_s, (refined, cov), (pose, measured_cov),
                                         self.gnss.gnss_age(stamp_s) if in_outage else None)
        if in_outage:
            self.stats.count("outage_poses")
            self.stats.values.update(tracking="odometry + map" if self.tracker.with_odometry else "map only",
                                     cnn_poses_refused=self.tracker.refused)
        if reset:
            self.stats.count("resets")
            self.get_logger().info("GRU state reset (time gap, stamp going back, or jump)",
                                   throttle_duration_sec=5.0)
        self._publish(conv.header(msg.header.stamp, self.map_frame), refined, cov, reset)
        self.stats.processed((time.perf_counter() - t0) * 1e3)

    def _publish(self, hdr, camera: Pose, cov: np.ndarray, new_trajectory: bool) -> None:
        """The refined pose: the camera's, and base_link's (covariance moved) on its topic, /tf and the path."""
        self.camera_pub.publish(conv.pose_with_covariance_to_msg(camera, cov, hdr))
        mounting = self.mount.mounting
        base = mounting.base_pose(camera)
        out = conv.pose_with_covariance_to_msg(base, mounting.base_covariance(camera, cov), hdr)
        self.pub.publish(out)
        if self.tf is not None:
            self.tf.publish(hdr.stamp, base)
            self.stats.values["tf"] = self.tf.mode
        self.stats.count("published")
        if self.path is not None:
            if new_trajectory:
                self.path.clear()       # a restarted GRU starts a new trajectory
            self.path.append(PoseStamped(header=out.header, pose=out.pose.pose))
            if self.path_pub.get_subscription_count():      # 500 poses a frame for no viewer: a tenth of the node
                self.path_pub.publish(Path(header=out.header, poses=list(self.path)))

    def on_set_pose(self, request: SetPose.Request, response: SetPose.Response) -> SetPose.Response:
        """The tracked pose set by hand: the GRU and the outage tracker start again from it, and it goes out as
        the refined pose (so the renderer predicts the next frames from it)."""
        msg = request.pose
        try:
            base, base_cov = self._read_pose(msg)
        except ValueError as e:
            response.success, response.message = False, f"set_pose refused: {e}"
            self.stats.drop(self.get_logger(), response.message)
            return response
        stamp = msg.header.stamp if stamp_ns(msg.header.stamp) or self.last_stamp is None else self.last_stamp
        mounting = self.mount.mounting
        camera = mounting.camera_pose(base)
        cov = np.zeros((6, 6)) if base_cov is None else mounting.camera_covariance(base, base_cov)
        self.smoother.reset()
        self.tracker.filter.stop()
        self.tracker.last = (stamp_ns(stamp) * 1e-9, camera, cov)
        self._publish(conv.header(stamp, self.map_frame), camera, cov, True)
        self.stats.count("set_pose")
        self.get_logger().info(f"set_pose: tracking from {np.round(base.t, 2).tolist()} (the GRU starts again)")
        response.success, response.message = True, ""
        return response


NODE = PoseGRUNode   # for `dels3d stack --single-process`


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(PoseGRUNode, args))


if __name__ == "__main__":
    main()
