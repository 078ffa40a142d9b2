"""renderer: label maps from the semantic map at the coarse GPS/IMU pose (read at each camera frame's
stamp, moved to the camera and onto the road) and at the refined pose, stamped with the camera image they
belong to. Tiles come from map_server's differential service as the vehicle moves; a render never waits for
a tile request, and a render made while tiles in view are still missing says so (LabelMap.tiles_missing).
`/dels3d/render/ready` (latched Bool) turns true once the tiles around the first pose (or an /initialpose)
are loaded."""

from __future__ import annotations

import contextlib
import sys
import time
from collections import deque

import numpy as np
from dels3d_msgs.msg import LabelMap, MapInfo
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseWithCovarianceStamped, TwistWithCovarianceStamped
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Bool

from ..core.camera import PinholeCamera
from ..core.coarse_pose import CoarsePolicy, CoarsePoseClock, CoarseVerdict
from ..core.geometry import Pose
from ..core.gnss_gate import CHI2_6DOF_999, GnssGatePolicy
from ..core.map_store import TILE_RADIUS
from ..core.outage import OutagePolicy
from ..core.pose_track import TrackLimits
from ..core.render import (
    ReferenceRenderer,
    RenderResult,
    open_renderer,
    splat_table,
    splat_table_in_range,
)
from ..core.road_prior import rectify_pose
from ..core.semantic_map import splat_range_for_spacing
from ..core.stamps import stamp_ns
from . import conversions as conv
from .diagnostics import Diagnostics
from .freshness import FRESHNESS_PARAMS, Freshness
from .managed import ManagedNode
from .odometry_input import VEHICLE_PARAMS, MountingSource, OdometryInput
from .qos import CAMERA_RELIABILITY, LATCHED, camera_qos
from .runner import StartupError, declare, declare_params, run_node
from .tile_feed import TileFeed


class Renderer(ManagedNode):
    owns_gl_context = True   # its callbacks must run on the thread that created it (EGL)

    def __init__(self) -> None:
        super().__init__("renderer")
        # the coarse label map is the pose CNN's input, drawn at its size (a larger render subsampled is not
        # the same picture: 87 % of its pixels agree); the refined one is the segmenter's prior
        self.sizes = {"render_coarse": (int(declare(self, "output_width", 152, "coarse label map width, pixels "
                                                                             "(the pose CNN's input)")),
                                        int(declare(self, "output_height", 128, "coarse label map height, pixels"))),
                      "render_refined": (int(declare(self, "refined_width", 304, "refined label map width, pixels")),
                                         int(declare(self, "refined_height", 256, "refined label map height, "
                                                                                  "pixels")))}
        self.with_depth = bool(declare(self, "render_depth", False, "also fill the 32FC1 depth image"))
        self.radius = float(declare(self, "tile_radius", TILE_RADIUS, "tiles within this distance (m) are kept loaded"))
        self.refetch = float(declare(self, "refetch_distance", 25.0, "ask for tiles again after moving this far (m)"))
        self.answer_points = int(declare(self, "tile_answer_points", 1_000_000,
                                         "at most this many points per tile answer, nearest tiles first (the rest "
                                         "is asked for at once); large answers stall DDS and this node; 0: all"))
        lod = float(declare(self, "lod_pixels", 8.0, "map cells where a 5 cm splat is smaller than this many "
                                                   "pixels draw a thinned subsample with larger splats; 0: all"))
        self.lod_pixels = lod if lod > 0 else None
        self.splat_range = tuple(float(v) for v in declare(
            self, "splat_range", [0.0, 0.0], "world size range (m) the map's Eq. 2 class splat sizes are mapped "
                                             "into; [0, 0]: derived from the map's point spacing"))
        # a GNSS outage: the refined trajectory, extrapolated to each camera frame, stands in for the coarse pose
        outage = OutagePolicy(
            float(declare(self, "gnss_timeout_s", 0.5, "camera time (s) without a GPS/IMU pose after which the "
                                                       "coarse label map is rendered at the refined pose "
                                                       "predicted to the frame; 0: never")),
            float(declare(self, "gnss_error_after_s", 5.0, "an outage this long (s) is an ERROR in /diagnostics "
                                                           "(a WARN before)")))
        # the GPS/IMU runs on its own clock: each camera frame's coarse pose is read off its recent poses
        wait_s = float(declare(self, "gnss_wait_s", 0.4, "wall time (s) a camera frame waits for a "
                                                                    "GPS/IMU pose stamped after it before its pose "
                                                                    "is extrapolated (or predicted)"))
        limits = TrackLimits(
            float(declare(self, "gnss_max_gap_s", 0.5, "GPS/IMU poses further apart than this (s) are not "
                                                       "interpolated between")),
            float(declare(self, "gnss_max_extrapolation_s", 0.1, "a frame at most this long (s) past the last "
                                                                 "GPS/IMU pose gets it extrapolated at constant "
                                                                 "velocity; further, the outage path")))
        # a GPS/IMU pose far from the tracked pose is a GNSS fault, until it lasts: then the track is lost
        gate = GnssGatePolicy(
            float(declare(self, "gnss_gate", CHI2_6DOF_999, "a GPS/IMU pose whose squared Mahalanobis distance "
                                                            "from the tracked pose predicted to its frame exceeds "
                                                            "this (chi-square, 6 dof) is refused and the prediction "
                                                            "rendered; 0: every one believed")),
            float(declare(self, "gnss_lost_after_s", 3.0, "refused this long (camera time, s), the tracked pose is "
                                                          "taken as lost: the graph relocalizes from GPS/IMU")))
        self.coarse_policy = CoarsePolicy(limits, outage, gate, wait_s)
        self.vehicle_params = declare_params(self, VEHICLE_PARAMS)
        self.camera_reliability = str(declare_params(self, [CAMERA_RELIABILITY])[CAMERA_RELIABILITY.name])
        self.freshness_params = declare_params(self, FRESHNESS_PARAMS)

    def configure(self) -> None:
        self.mount = MountingSource(self, self.vehicle_params, lambda why: self._reject("inputs", why))
        self.odometry_input = OdometryInput(self.vehicle_params, self.mount)
        self.clock = CoarsePoseClock(self.coarse_policy)       # each frame's coarse pose, on the wall clock
        self.gl = open_renderer(splat_table({}))
        if isinstance(self.gl, ReferenceRenderer):
            self.get_logger().warning("no EGL OpenGL context: rendering with the numpy reference (slow)")

        self.diag = Diagnostics(self)
        self.stats = {g: self.diag.group(g) for g in ("render_coarse", "render_refined", "tiles", "inputs", "gnss",
                                                     "gnss_gate")}
        # newest first: the frame clock (camera_info) and the refined poses' label maps (nodes/freshness.py)
        self.fresh = {g: Freshness(self.freshness_params, self.stats[g]) for g in ("render_coarse", "render_refined")}
        self.camera: PinholeCamera | None = None      # at the source image's size
        self.cameras: dict[str, PinholeCamera] = {}
        self.frame_id = "camera_optical"
        self.map_frame = "map"          # the frame poses must be in: the map's, once its info comes
        self.bounds: tuple[np.ndarray, np.ndarray] | None = None
        self._before_camera_info: deque = deque(maxlen=10)   # poses that came before the first camera_info
        self.tiles = TileFeed(self, self.gl, self.run_for_gl, self.stats["tiles"],
                              lambda why: self._reject("tiles", why), self.radius, self.refetch, self.answer_points)
        # runs only while frames wait for their GPS/IMU pose: an idle node costs nothing
        self._gnss_timer = self.create_timer(0.02, self._cover_frames)
        self._gnss_timer.cancel()

        try:
            qos = camera_qos(self.camera_reliability)         # a replay's frames: reliable (qos.py says why)
        except ValueError as e:
            raise StartupError(str(e)) from None
        coarse, refined = self.fresh["render_coarse"], self.fresh["render_refined"]
        self.create_subscription(CameraInfo, "/camera/camera_info", coarse.only(self.on_camera_info), coarse.qos(qos))
        # deep queues: no pose may be lost while another callback (a 13 MB tile answer arriving) runs
        self.create_subscription(PoseWithCovarianceStamped, "/gnss_imu/pose", self.on_gnss_pose, 100)
        self.create_subscription(PoseWithCovarianceStamped, "/dels3d/pose/refined_camera", self.on_refined_pose, 100)
        # the same poses again, newest first, for their label maps: the track above wants each of them
        self.create_subscription(PoseWithCovarianceStamped, "/dels3d/pose/refined_camera",
                                 refined.only(self.on_refined_render), refined.depth)
        self.create_subscription(TwistWithCovarianceStamped, "/vehicle/twist", self.on_twist, 100)
        self.create_subscription(MapInfo, "/dels3d/map/info", self.on_map_info, LATCHED)
        self.pubs = {"render_coarse": self.create_publisher(LabelMap, "/dels3d/render/coarse", 100),
                     "render_refined": self.create_publisher(LabelMap, "/dels3d/render/refined", 100)}
        self.ready_pub = self.create_publisher(Bool, "/dels3d/render/ready", LATCHED)
        self.stats["tiles"].values["ready"] = False
        # the standard initial-pose topic (RViz, nav2, Autoware): load the tiles there before the drive starts
        self.create_subscription(PoseWithCovarianceStamped, "/initialpose", self.on_initial_pose, 10)

    def activate(self) -> None:
        self.ready_pub.publish(Bool(data=self.tiles.ready))

    # --- inputs ----------------------------------------------------------------------

    def on_camera_info(self, msg: CameraInfo) -> None:
        try:
            cam = conv.msg_to_camera(msg)
        except ValueError as e:
            return self._reject("inputs", f"camera_info dropped: {e}")
        self.camera = cam
        self.cameras = {group: cam.scaled(*size) for group, size in self.sizes.items()}
        self.frame_id = msg.header.frame_id or self.frame_id
        while self._before_camera_info:
            self.on_refined_render(self._before_camera_info.popleft())
        self.clock.add_frame(stamp_ns(msg.header.stamp), time.monotonic())
        self._cover_frames()

    # --- the coarse pose of each camera frame (core/coarse_pose): its verdicts said and rendered ----------

    def on_gnss_pose(self, msg: PoseWithCovarianceStamped) -> None:
        group = self.stats["gnss"]
        if msg.header.frame_id not in (self.map_frame, ""):
            return self._reject("gnss", f"GPS/IMU pose dropped: frame {msg.header.frame_id!r}, not the map's "
                                        f"{self.map_frame!r}")
        try:
            pose = conv.msg_to_pose(msg.pose.pose)
            covariance = conv.msg_to_covariance(msg.pose.covariance)     # None: unknown
        except ValueError as e:
            return self._reject("gnss", f"GPS/IMU pose dropped: {e}")
        stamp = stamp_ns(msg.header.stamp)
        note, late = self.clock.add_gnss(stamp, pose, covariance)
        if note in ("duplicate", "out of order"):
            return self._reject("gnss", f"GPS/IMU pose dropped: {note} (stamp {stamp * 1e-9:.3f} s, the last "
                                        f"{self.clock.track.latest_ns * 1e-9:.3f} s)")
        if note == "restart":
            self.get_logger().info("GPS/IMU stamps jumped back (a replay looped?): its buffer starts again")
        if note is not None:
            group.count(f"{note}s")
        if late:      # its frame went on with an extrapolated or predicted pose
            group.count("late")
        if group.condition is not None:
            group.clear_condition()
            self.get_logger().info("GPS/IMU poses again: the coarse label map follows them")
        self.tiles.request(pose.t)
        self._cover_frames()

    def on_refined_pose(self, msg: PoseWithCovarianceStamped) -> None:
        with contextlib.suppress(ValueError):        # a bad pose is counted by on_refined_render
            self.clock.on_refined(stamp_ns(msg.header.stamp) * 1e-9, conv.msg_to_pose(msg.pose.pose),
                                  conv.msg_to_covariance(msg.pose.covariance))

    def on_twist(self, msg: TwistWithCovarianceStamped) -> None:
        try:
            self.clock.add_odometry(*self.odometry_input(msg))
        except ValueError as e:
            self._reject("inputs", f"odometry dropped: {e}")

    def _cover_frames(self) -> None:
        """Each frame the clock has decided gets its coarse label map; the timer runs while frames wait."""
        for verdict in self.clock.ready(time.monotonic(), self.mount.mounting.camera_pose):
            self._say(verdict)
            if verdict.pose is not None:
                self._render(verdict.stamp_ns, verdict.pose, "render_coarse", True)
        if self.clock.waiting and self._gnss_timer.is_canceled():
            self._gnss_timer.reset()
        elif not self.clock.waiting and not self._gnss_timer.is_canceled():
            self._gnss_timer.cancel()

    def _say(self, verdict: CoarseVerdict) -> None:
        """A frame's verdict in /diagnostics, and logged once per burst."""
        group, read = self.stats["gnss"], verdict.read
        if read is not None:
            group.count("extrapolated" if read.extrapolated_s > 0 else "interpolated")
            group.values["interpolation_span_ms"] = round(read.span_s * 1e3, 1)
            if read.extrapolated_s > 0:
                group.values["extrapolated_ms"] = round(read.extrapolated_s * 1e3, 1)
            self._say_mounting()
            self._say_gate(verdict.gate, verdict.stamp_ns * 1e-9)
        if verdict.source in ("interpolated", "extrapolated"):
            return
        if verdict.source == "without_pose":
            return group.count("frames_without_pose")
        age = verdict.outage_age_s
        if age is not None:
            group.values["age_s"] = round(age, 2)
            error = age > self.coarse_policy.outage.error_after_s
            if group.condition is None or (error and group.condition[0] != DiagnosticStatus.ERROR):
                self.get_logger().warning(f"no GPS/IMU pose for {age:.1f} s: rendering at the refined pose "
                                          "predicted to each frame")
            group.set_condition(DiagnosticStatus.ERROR if error else DiagnosticStatus.WARN,
                                f"GPS/IMU stale for {age:.1f} s: rendering at the predicted pose")
        if verdict.source == "predicted":
            return group.count("predicted")
        group.count("frames_without_prediction")      # the frame goes without a coarse label map: a lost frame
        latest = self.clock.track.latest_ns
        self.get_logger().warning(
            f"frame {verdict.stamp_ns * 1e-9:.3f} s has no coarse pose: the GPS/IMU's last is "
            f"{'none' if latest is None else f'{(latest - verdict.stamp_ns) * 1e-9:+.3f} s from it'} after "
            f"waiting {self.coarse_policy.wait_s} s, and no refined pose to predict from", throttle_duration_sec=5.0)

    def _say_mounting(self) -> None:
        """The mounting's source in /diagnostics, logged when it changes (a bag without one gives nonsense)."""
        source = self.mount.source
        if self.stats["inputs"].values.get("mounting") != source:
            self.stats["inputs"].values["mounting"] = source
            self.get_logger().info(f"camera mounting: {source}")

    def _say_gate(self, verdict: str, t: float) -> None:
        """The gate's verdict on a frame's GPS/IMU pose, in /diagnostics and logged once per burst."""
        group, gate = self.stats["gnss_gate"], self.clock.gate
        group.values.update(last_d2=round(gate.last_d2, 2), last_distance_m=round(gate.last_distance_m, 2))
        if verdict == "refuse":
            group.count("refused")
            if group.condition is None:
                self.get_logger().warning(f"GPS/IMU pose refused: {gate.last_distance_m:.1f} m from the tracked "
                                          f"pose (d^2 {gate.last_d2:.0f} > {gate.policy.gate:.1f}): rendering at "
                                          "the prediction")
            group.set_condition(DiagnosticStatus.WARN, f"GPS/IMU refused for {gate.refused_for_s(t):.1f} s: "
                                                       f"{gate.last_distance_m:.1f} m from the tracked pose")
        elif verdict == "relocalize":
            group.count("relocalizations")
            self.get_logger().warning(f"lost: GPS/IMU has disagreed with the tracked pose for "
                                      f"{gate.policy.lost_after_s:.1f} s ({gate.last_distance_m:.1f} m): "
                                      "relocalizing from GPS/IMU")
            group.set_condition(DiagnosticStatus.WARN, f"lost at {t:.1f} s: relocalized from GPS/IMU "
                                                       f"({gate.last_distance_m:.1f} m away)")
            self.diag.publish()        # now, not at the next period: the condition may clear before it
        elif group.condition is not None and gate.last_d2 <= gate.policy.gate:
            group.clear_condition()
            self.get_logger().info("GPS/IMU agrees with the tracked pose again")

    def on_map_info(self, msg: MapInfo) -> None:
        sizes = {c.id: c.splat_size for c in msg.classes if c.splat_size > 0}
        lo, hi = self.splat_range if self.splat_range[1] > 0 else splat_range_for_spacing(msg.point_spacing)
        self.gl.set_splat(splat_table_in_range(sizes, (lo, hi)))
        self.stats["tiles"].values["splat_range_m"] = f"{lo:.4f}-{hi:.4f}"
        self.bounds = (np.array([msg.min.x, msg.min.y]), np.array([msg.max.x, msg.max.y]))
        self.tiles.on_map_info(msg)
        self.map_frame = msg.header.frame_id or self.map_frame
        self.get_logger().info(f"map info: {msg.num_points} points in {len(msg.tiles)} tiles")

    def on_initial_pose(self, msg: PoseWithCovarianceStamped) -> None:
        try:
            pose = conv.msg_to_pose(msg.pose.pose)
        except ValueError as e:
            return self._reject("inputs", f"initial pose dropped: {e}")
        self.tiles.request(pose.t)

    def on_refined_render(self, msg: PoseWithCovarianceStamped) -> None:
        """A refined pose's label map (the segmenter's prior), at the refined label map's size, as it is."""
        group = "render_refined"
        if self.camera is None:
            if len(self._before_camera_info) == self._before_camera_info.maxlen:
                self._reject(group, "pose dropped: no valid camera_info received yet")
            self._before_camera_info.append(msg)
            return
        if msg.header.frame_id not in (self.map_frame, ""):
            return self._reject(group, f"pose dropped: frame {msg.header.frame_id!r}, not the map's "
                                       f"{self.map_frame!r}")
        try:
            pose = conv.msg_to_pose(msg.pose.pose)
        except ValueError as e:
            return self._reject(group, f"pose dropped: {e}")
        self._render(stamp_ns(msg.header.stamp), pose, group, False)

    def _render(self, stamp: int, pose: Pose, group: str, use_road_prior: bool) -> None:
        t0 = time.perf_counter()
        stats = self.stats[group]
        self.run_for_gl()
        self.tiles.request(pose.t)
        input_pose = pose
        moved = False
        if use_road_prior:
            pose, moved = rectify_pose(pose, self.tiles.road)
        camera = self.cameras[group]
        result = self.gl.render(pose, camera, with_depth=self.with_depth, lod_pixels=self.lod_pixels)
        result.moved_to_road = moved
        xy = pose.t[:2]
        outside = self.bounds is None or bool(np.any(xy < self.bounds[0]) or np.any(xy > self.bounds[1]))
        missing = self.tiles.missing(pose, self.camera)
        out = self._to_msg(result, input_pose, conv.Time(sec=stamp // 10**9, nanosec=stamp % 10**9), outside, camera)
        out.tiles_missing = missing
        self.pubs[group].publish(out)
        stats.count("rendered")
        if outside:
            stats.count("outside_map")
        if missing:
            stats.count("rendered_with_tiles_missing")
        stats.processed((time.perf_counter() - t0) * 1e3)

    def _to_msg(self, result: RenderResult, input_pose: Pose, stamp, outside: bool, camera: PinholeCamera) -> LabelMap:
        hdr = conv.header(stamp, self.frame_id)
        msg = LabelMap(header=hdr, pose=conv.pose_to_msg(result.pose), input_pose=conv.pose_to_msg(input_pose),
                       moved_to_road=result.moved_to_road, outside_map=outside, coverage=result.coverage,
                       labels=conv.image_to_msg(result.labels, "mono8", hdr),
                       camera_info=conv.camera_to_msg(camera, hdr))
        if result.depth is not None:
            msg.depth = conv.image_to_msg(result.depth, "32FC1", hdr)
        return msg

    def _reject(self, group: str, why: str) -> None:
        self.stats[group].drop(self.get_logger(), why)

    def run_for_gl(self) -> None:
        """GL thread: the tiles the worker has prepared go in; said once when the first tiles are all in."""
        if self.tiles.run_for_gl():
            self.ready_pub.publish(Bool(data=True))
            self.get_logger().info(f"ready: {len(self.gl.tiles)} tiles loaded around the first pose")

    def release(self) -> None:
        if hasattr(self, "tiles"):
            self.tiles.release()


NODE = Renderer   # for `dels3d stack --single-process`


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(Renderer, args))


if __name__ == "__main__":
    main()
