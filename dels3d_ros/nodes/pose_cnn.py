"""pose_cnn: the camera image and the label map rendered at the coarse pose, paired by exact stamp, into
the pose CNN; the corrected pose goes out on /dels3d/pose/cnn with the image's stamp. Its covariance is
the spread of the recent corrections' disagreement with a constant-velocity track of the CNN's own poses
(core/localization/inference.ResidualCovariance), not a constant.

With `align` the pose is then registered to the map (localization/align_track.AlignmentTrack): the image segmented by
the segment CNN without a prior, its class boundaries aligned to the map's projection from the last aligned pose
carried to this frame, or searched from the CNN's pose; the aligned pose and the covariance of its solve go out
instead, and where neither solve is accepted the search's start with the CNN's covariance, counted in
/diagnostics. It runs here, not in a node of
its own: it needs the image and the CNN's pose of the same frame, which this node pairs already, and a node
between would add a hop and a second copy of every image to the graph."""

from __future__ import annotations

import sys
import time

from dels3d_msgs.msg import LabelMap
from geometry_msgs.msg import PoseWithCovarianceStamped, TwistWithCovarianceStamped
from sensor_msgs.msg import Image

from ..core.localization.align_track import AlignmentTrack, configs_for
from ..core.localization.inference import PoseCorrector, ResidualCovariance, Segmenter
from ..core.localization.odometry import Odometry
from ..core.map.map_store import TileWindow, open_map
from ..core.pairing import ExactStampPairer
from ..core.render.renderer import map_splat_table, open_renderer
from ..core.stamps import stamp_ns
from ..core.weights import WeightsError, weights_path
from . import conversions as conv
from .camera_image import (
    CAMERA_IMAGE_PARAMS,
    CameraAspectGuard,
    camera_image_rgb,
    check_frame_input,
    subscribe_camera_image,
)
from .diagnostics import Diagnostics
from .freshness import FRESHNESS_PARAMS, Freshness
from .managed import ManagedNode
from .odometry_input import VEHICLE_PARAMS, MountingSource, OdometryInput
from .qos import DEEP
from .runner import Param, StartupError, declare_params, run_node
from .shared_params import DEVICE, THREADS, TILES_AROUND

PARAMS = (
    Param("weights", "", "pose CNN weights (.safetensors); empty: the ones the package ships"),
    THREADS,
    DEVICE,
    Param("iterations", 1, "pose CNN passes: each one after the first renders the map again at the last "
                           "pass's pose (needs map_path)", (1, 5)),
    Param("map_path", "", "map folder for the renders of passes after the first; empty: none"),
    TILES_AROUND,                  # of map_path, for the passes after the first
    Param("pairing_capacity", 30, "frames waiting for their image or label map before the oldest is dropped",
          (1, 1000)),
    Param("align", False, "register the image's segmentation to the map after the CNN and publish that pose "
                          "(needs map_path; the node then also runs the segment CNN)"),
    Param("segmenter_weights", "", "the segment CNN without a prior that alignment segments with (.safetensors); "
                                   "empty: the one the package ships"),
    *CAMERA_IMAGE_PARAMS,
    *VEHICLE_PARAMS,
    *FRESHNESS_PARAMS,
)


class PoseCNNNode(ManagedNode):
    owns_gl_context = True   # with iterations > 1 it renders (EGL: on the thread that made the context)

    def __init__(self) -> None:
        super().__init__("pose_cnn")
        self.params = declare_params(self, PARAMS)

    def configure(self) -> None:
        p = self.params
        path = weights_path(p["weights"], "pose_cnn.safetensors")
        try:
            self.corrector = PoseCorrector(path, int(p["threads"]), str(p["device"]))
        except (WeightsError, ValueError) as e:
            raise StartupError(str(e)) from None
        self.iterations = int(p["iterations"])
        self.renderer = None
        self.align = bool(p["align"])
        if self.iterations > 1 or self.align:
            if not p["map_path"]:
                raise StartupError(f"iterations {self.iterations} / align {self.align} needs map_path (the map to "
                                   "render from)")
            try:
                smap = open_map(p["map_path"], cache_points=0)   # the index; tiles read around the pose into GL
                self.renderer = TileWindow(smap, open_renderer(map_splat_table(smap)), float(p["tile_radius"]))
            except (OSError, ValueError) as e:
                raise StartupError(f"map_path {p['map_path']}: {e}") from None
        self.segmenter = self.track = None
        if self.align:
            seg_path = weights_path(p["segmenter_weights"], "segnet.safetensors")
            try:
                self.segmenter = Segmenter(seg_path, int(p["threads"]), str(p["device"]))
            except (WeightsError, ValueError) as e:
                raise StartupError(str(e)) from None
            if self.segmenter.uses_prior:
                raise StartupError(f"segmenter_weights {seg_path}: a segment CNN with a label prior; alignment "
                                   "segments before the refined pose exists: give one without (--prior none)")
            self.splat = map_splat_table(smap)
            # the tracker carries the last aligned pose to each frame by the car's odometry (the camera's motion)
            self.odometry, self.last_stamp_s = Odometry(), None
            self.odometry_input = OdometryInput(p, MountingSource(self, p, lambda why: self.stats.drop(
                self.get_logger(), why)))
            self.create_subscription(TwistWithCovarianceStamped, "/vehicle/twist", self.on_twist, DEEP)
        self.pairer = ExactStampPairer(("image", "render"), int(p["pairing_capacity"]))
        self.covariance = ResidualCovariance.for_passes(self.iterations)
        self.diag = Diagnostics(self)
        self.stats = self.diag.group("pose_cnn")
        self.fresh = Freshness(p, self.stats)
        self.aspect = CameraAspectGuard(self, p, self.corrector.input_size, path, "dels3d train pose-cnn DATASET",
                                        self.stats)
        self.pub = self.create_publisher(PoseWithCovarianceStamped, "/dels3d/pose/cnn", DEEP)
        # the renderer picks the frames (the newest when it falls behind) and this node follows: its label maps
        # newest first, the images queued (each waits in the pairer for its label map)
        self.rectify = subscribe_camera_image(self, p, self.fresh.only(lambda m: self.on_input("image", m)),
                                              lambda why: self.stats.drop(self.get_logger(), why),
                                              hints=self.diag.group("camera"))
        self.create_subscription(LabelMap, "/dels3d/render/coarse",
                                 self.fresh.only(lambda m: self.on_input("render", m)), self.fresh.depth)
        self.get_logger().info(f"pose CNN from {path}, input {self.corrector.input_size[0]}x"
                               f"{self.corrector.input_size[1]}")

    def on_input(self, name: str, msg) -> None:
        try:     # a bad frame is refused now, so that it does not take a valid one's place in the pairer
            check_frame_input(name, msg)
        except ValueError as e:
            return self.stats.drop(self.get_logger(), f"{name} dropped: {e}")
        stamp = stamp_ns(msg.header.stamp)
        pair = self.pairer.add(name, stamp, msg)
        self.stats.values.update(evicted=self.pairer.evicted, late=self.pairer.late)
        if pair is not None:
            self.on_pair(pair["image"], pair["render"])

    def on_pair(self, image_msg: Image, render: LabelMap) -> None:
        t0 = time.perf_counter()
        try:
            image = camera_image_rgb(image_msg)
            if self.aspect.refuses(image.shape[1], image.shape[0]):
                return
            image = self.rectify(image)
            labels = conv.msg_to_image(render.labels)
            if labels.ndim != 2:
                raise ValueError(f"label map encoding {render.labels.encoding!r} (expected mono8)")
            if abs(image.shape[1] / image.shape[0] - labels.shape[1] / labels.shape[0]) > 0.02:
                raise ValueError(f"image {image.shape[1]}x{image.shape[0]} and label map "
                                 f"{labels.shape[1]}x{labels.shape[0]} differ in aspect")
            coarse = conv.msg_to_pose(render.pose)
        except ValueError as e:
            self.stats.drop(self.get_logger(), f"frame dropped: {e}")
            return
        if self.renderer is None:
            pose = self.corrector.correct([image], [labels], [coarse])[0]
        else:
            camera = conv.msg_to_camera(render.camera_info)
            pose = self.corrector.refine(image, labels, coarse, lambda q: self.renderer.render(
                q, camera, lod_pixels=8.0).labels, self.iterations)
        stamp_s = stamp_ns(image_msg.header.stamp) * 1e-9
        cov, reset = self.covariance.update(stamp_s, pose)
        if reset:
            self.stats.count("covariance_resets")
        if self.align:
            try:
                camera = conv.msg_to_camera(render.camera_info).scaled(image.shape[1], image.shape[0])
            except ValueError as e:
                return self.stats.drop(self.get_logger(), f"frame dropped: label map camera_info: {e}")
            pose, cov = self.aligned(stamp_s, image, camera, pose, cov)
        self.pub.publish(conv.pose_with_covariance_to_msg(pose, cov, conv.header(image_msg.header.stamp, "map")))
        self.stats.count("published")
        self.stats.processed((time.perf_counter() - t0) * 1e3)


    def on_twist(self, msg) -> None:
        try:
            self.odometry.add(*self.odometry_input(msg))
        except ValueError as e:
            self.stats.drop(self.get_logger(), f"odometry dropped: {e}")

    def aligned(self, stamp_s: float, image, camera, pose, cov):
        """The frame's pose and covariance after the alignment (the CNN's where it is refused), counted; camera:
        the image's (the segmenter's learned label offset follows the images' size: configs_for)."""
        if self.track is None or self.track.tracker.cameras[-1] != camera.scaled(*self.segmenter.input_size):
            self.track = AlignmentTrack(self.render_for_alignment, camera,
                                        *configs_for(self.segmenter.input_size, camera), splat=self.splat)
        t0 = time.perf_counter()
        labels = self.segmenter.segment([image])[0]
        motion = None if self.last_stamp_s is None else self.odometry.motion(self.last_stamp_s, stamp_s)
        self.last_stamp_s = stamp_s
        out = self.track.update(stamp_s, labels, pose, cov, motion)
        group = self.diag.group("alignment")
        group.count(out.mode)
        if not out.result.converged:
            group.values["last_refusal"] = out.result.reason
        group.values.update(renders=out.result.renders, points=out.result.points,
                            inlier_share=round(out.result.inlier_share, 3))
        group.processed((time.perf_counter() - t0) * 1e3)
        return out.result.pose, out.result.covariance

    def render_for_alignment(self, pose, camera, lod_pixels):
        out = self.renderer.render(pose, camera, with_depth=True, lod_pixels=lod_pixels)
        return out.labels, out.depth

    def release(self) -> None:
        if getattr(self, "renderer", None) is not None:
            self.renderer.release()


NODE = PoseCNNNode   # for `dels3d stack --single-process`


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(PoseCNNNode, args))


if __name__ == "__main__":
    main()
