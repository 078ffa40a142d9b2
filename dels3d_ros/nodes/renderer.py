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
from geometry_msgs.msg import PoseWithCovarianceStamped, TwistWithCovarianceStamped
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Bool

from ..core.camera import COARSE_LABEL_MAP_SIZE, MAX_SIZE, REFINED_LABEL_MAP_SIZE, PinholeCamera
from ..core.geometry import Pose
from ..core.localization.coarse_pose import CoarsePoseClock
from ..core.map.road_prior import rectify_pose
from ..core.map.semantic_map import splat_range_for_spacing
from ..core.render.renderer import (
    ReferenceRenderer,
    RenderResult,
    open_renderer,
    splat_table,
    splat_table_in_range,
)
from ..core.stamps import stamp_ns
from . import conversions as conv
from .coarse_report import COARSE_PARAMS, CoarseReport, coarse_policy
from .diagnostics import Diagnostics
from .freshness import FRESHNESS_PARAMS, Freshness
from .managed import ManagedNode
from .odometry_input import VEHICLE_PARAMS, MountingSource, OdometryInput
from .qos import CAMERA_RELIABILITY, DEEP, LATCHED, camera_qos
from .runner import Param, StartupError, declare_params, run_node
from .shared_params import TILES_AROUND
from .tile_feed import TileFeed

PARAMS = (
    # the coarse label map is the pose CNN's input, drawn at its size (a larger render subsampled is not the same
    # picture: 87 % of its pixels agree); the refined one is the segmenter's prior
    Param("output_width", COARSE_LABEL_MAP_SIZE[0], "coarse label map width, pixels (the pose CNN's input)",
          (1, MAX_SIZE)),
    Param("output_height", COARSE_LABEL_MAP_SIZE[1], "coarse label map height, pixels", (1, MAX_SIZE)),
    Param("refined_width", REFINED_LABEL_MAP_SIZE[0], "refined label map width, pixels (the segmenter's prior)",
          (1, MAX_SIZE)),
    Param("refined_height", REFINED_LABEL_MAP_SIZE[1], "refined label map height, pixels", (1, MAX_SIZE)),
    Param("render_depth", False, "also fill the 32FC1 depth image"),
    TILES_AROUND,
    Param("refetch_distance", 25.0, "ask for tiles again after moving this far (m)", (0.0, 1e6)),
    Param("tile_answer_points", 1_000_000, "at most this many points per tile answer, nearest tiles first (the rest "
                                           "is asked for at once); large answers stall DDS and this node; 0: all",
          (0, 2**31 - 1)),
    Param("splat_range", [0.0, 0.0], "world size range (m) the map's Eq. 2 class splat sizes are mapped into; "
                                     "[0, 0]: derived from the map's point spacing"),
    Param("lod_pixels", 8.0, "map cells where a 5 cm splat is smaller than this many pixels draw a thinned "
                             "subsample with larger splats; 0: all", (0.0, 1e4)),
    CAMERA_RELIABILITY,
    *COARSE_PARAMS,
    *VEHICLE_PARAMS,
    *FRESHNESS_PARAMS,
)


class Renderer(ManagedNode):
    owns_gl_context = True   # its callbacks must run on the thread that created it (EGL)

    def __init__(self) -> None:
        super().__init__("renderer")
        self.params = declare_params(self, PARAMS)

    def configure(self) -> None:
        p = self.params
        self.sizes = {"render_coarse": (int(p["output_width"]), int(p["output_height"])),
                      "render_refined": (int(p["refined_width"]), int(p["refined_height"]))}
        lod, self.splat_range = float(p["lod_pixels"]), tuple(float(v) for v in p["splat_range"])
        self.lod_pixels = lod if lod > 0 else None
        self.mount = MountingSource(self, p, lambda why: self._reject("inputs", why))
        self.odometry_input = OdometryInput(p, self.mount)
        self.clock = CoarsePoseClock(coarse_policy(p))       # each frame's coarse pose, on the wall clock
        self.gl = open_renderer(splat_table({}))
        if isinstance(self.gl, ReferenceRenderer):
            self.get_logger().warning("no EGL OpenGL context: rendering with the numpy reference (slow)")

        self.diag = Diagnostics(self)
        self.stats = {g: self.diag.group(g) for g in ("render_coarse", "render_refined", "tiles", "inputs", "gnss",
                                                     "gnss_gate")}
        # newest first: the frame clock (camera_info) and the refined poses' label maps (nodes/freshness.py)
        self.fresh = {g: Freshness(p, self.stats[g]) for g in ("render_coarse", "render_refined")}
        self.report = CoarseReport(self, self.stats, self.clock, self.mount)
        self.camera: PinholeCamera | None = None      # at the source image's size
        self.cameras: dict[str, PinholeCamera] = {}
        self.frame_id = "camera_optical"
        self.map_frame = "map"          # the frame poses must be in: the map's, once its info comes
        self.bounds: tuple[np.ndarray, np.ndarray] | None = None
        self._before_camera_info: deque = deque(maxlen=10)   # poses that came before the first camera_info
        self.tiles = TileFeed(self, self.gl, self.run_for_gl, self.stats["tiles"],
                              lambda why: self._reject("tiles", why), float(p["tile_radius"]),
                              float(p["refetch_distance"]), int(p["tile_answer_points"]))
        # runs only while frames wait for their GPS/IMU pose: an idle node costs nothing
        self._gnss_timer = self.create_timer(0.02, self._cover_frames)
        self._gnss_timer.cancel()

        try:
            qos = camera_qos(str(p[CAMERA_RELIABILITY.name]))         # a replay's frames: reliable (qos.py says why)
        except ValueError as e:
            raise StartupError(str(e)) from None
        coarse, refined = self.fresh["render_coarse"], self.fresh["render_refined"]
        self.create_subscription(CameraInfo, "/camera/camera_info", coarse.only(self.on_camera_info), coarse.qos(qos))
        self.create_subscription(PoseWithCovarianceStamped, "/gnss_imu/pose", self.on_gnss_pose, DEEP)
        self.create_subscription(PoseWithCovarianceStamped, "/dels3d/pose/refined_camera", self.on_refined_pose, DEEP)
        # the same poses again, newest first, for their label maps: the track above wants each of them
        self.create_subscription(PoseWithCovarianceStamped, "/dels3d/pose/refined_camera",
                                 refined.only(self.on_refined_render), refined.depth)
        self.create_subscription(TwistWithCovarianceStamped, "/vehicle/twist", self.on_twist, DEEP)
        self.create_subscription(MapInfo, "/dels3d/map/info", self.on_map_info, LATCHED)
        self.pubs = {"render_coarse": self.create_publisher(LabelMap, "/dels3d/render/coarse", DEEP),
                     "render_refined": self.create_publisher(LabelMap, "/dels3d/render/refined", DEEP)}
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

    # --- the coarse pose of each camera frame (core/localization/coarse_pose): its verdicts said and rendered

    def on_gnss_pose(self, msg: PoseWithCovarianceStamped) -> None:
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
        self.report.heard(note, late)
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
            self.report.say(verdict)
            if verdict.pose is not None:
                self._render(verdict.stamp_ns, verdict.pose, "render_coarse", True)
        if self.clock.waiting and self._gnss_timer.is_canceled():
            self._gnss_timer.reset()
        elif not self.clock.waiting and not self._gnss_timer.is_canceled():
            self._gnss_timer.cancel()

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
        result = self.gl.render(pose, camera, with_depth=bool(self.params["render_depth"]),
                                lod_pixels=self.lod_pixels)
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
