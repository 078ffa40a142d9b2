"""segmenter: the camera image and the label map rendered at the refined pose, paired by exact stamp, into the
segment CNN; class ids go out on /dels3d/segmentation (mono8) and the class colours blended over the image on
/dels3d/segmentation/color (rgb8, made only while something subscribes), both at the network's input size with
the image's stamp. An image whose label map has not come within `prior_timeout_s` is segmented from the image
alone (the image-only model), counted and said in /diagnostics, rather than waited for."""

from __future__ import annotations

import sys
import time

import cv2
import numpy as np
from dels3d_msgs.msg import LabelMap
from sensor_msgs.msg import Image

from ..core.labels import DEFAULT_TABLE
from ..core.localization.inference import Segmenter
from ..core.pairing import ExactStampPairer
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
from .runner import Param, StartupError, declare_params, run_node
from .shared_params import DEVICE, THREADS

PARAMS = (
    Param("weights", "", "segment CNN with the label prior (.safetensors); empty: the package's segnet_pose_rnn"),
    Param("fallback_weights", "", "image-only segment CNN for frames without a label map; empty: the package's "
                                  "segnet"),
    THREADS,
    DEVICE,
    Param("prior_timeout_s", 0.5, "how long an image waits for its label map before it is segmented alone, s",
          (0.0, 10.0)),
    Param("overlay_alpha", 0.5, "weight of the class colours over the image on /dels3d/segmentation/color",
          (0.0, 1.0)),
    Param("pairing_capacity", 30, "frames waiting for their image or label map before the oldest is dropped",
          (1, 1000)),
    *CAMERA_IMAGE_PARAMS,
    *FRESHNESS_PARAMS,
)
MAX_ASPECT_DIFFERENCE = 0.02      # a label map of another size but this aspect is rescaled; of another aspect, refused


class SegmenterNode(ManagedNode):
    def __init__(self) -> None:
        super().__init__("segmenter")
        self.params = declare_params(self, PARAMS)

    def configure(self) -> None:
        p = self.params
        paths = (weights_path(p["weights"], "segnet_pose_rnn.safetensors"),
                 weights_path(p["fallback_weights"], "segnet.safetensors"))
        try:
            self.with_prior, self.image_only = (Segmenter(path, int(p["threads"]), str(p["device"])) for path in paths)
        except (WeightsError, ValueError) as e:
            raise StartupError(str(e)) from None
        if not self.with_prior.uses_prior or self.image_only.uses_prior:
            raise StartupError(f"weights {paths[0]} must take a label prior and fallback_weights {paths[1]} not")
        self.size = self.with_prior.input_size
        self.timeout_s, self.alpha = float(p["prior_timeout_s"]), float(p["overlay_alpha"])
        self.pairer = ExactStampPairer(("image", "render"), int(p["pairing_capacity"]))
        self.diag = Diagnostics(self)
        self.stats = self.diag.group("segmenter")
        self.fresh = Freshness(p, self.stats)
        self.stats.values["prior"] = "waiting for the first frame"
        self.aspect = CameraAspectGuard(self, p, self.size, paths[0], "dels3d train segnet DATASET", self.stats)
        self.pub = self.create_publisher(Image, "/dels3d/segmentation", 10)
        self.color_pub = self.create_publisher(Image, "/dels3d/segmentation/color", 10)
        # the renderer picks the frames and this node follows: its label maps newest first, the images queued
        # (each waits in the pairer for its label map, which comes after the pose CNN and the GRU)
        self.rectify = subscribe_camera_image(self, p, self.fresh.only(lambda m: self.on_input("image", m)),
                                              lambda why: self.stats.drop(self.get_logger(), why),
                                              hints=self.diag.group("camera"))
        self.create_subscription(LabelMap, "/dels3d/render/refined",
                                 self.fresh.only(lambda m: self.on_input("render", m)),
                                 self.fresh.depth)
        # runs only while images wait for their label map: an idle node costs nothing
        self.stale_timer = self.create_timer(max(self.timeout_s / 4, 0.02), self.on_timer)
        self.stale_timer.cancel()
        self.get_logger().info(f"segment CNN from {paths[0]} (image alone: {paths[1]}), {self.size[0]}x{self.size[1]}")

    def on_input(self, name: str, msg) -> None:
        try:     # a bad frame is refused now, so that it does not take a valid one's place in the pairer
            check_frame_input(name, msg)
        except ValueError as e:
            return self.stats.drop(self.get_logger(), f"{name} dropped: {e}")
        stamp = stamp_ns(msg.header.stamp)
        pair = self.pairer.add(name, stamp, msg, time.monotonic())
        self.stats.values.update(evicted=self.pairer.evicted, late=self.pairer.late)
        if pair is not None:
            self.segment(pair["image"], pair["render"])
        elif self.stale_timer.is_canceled():
            self.stale_timer.reset()

    def on_timer(self) -> None:
        now, max_age_s = time.monotonic(), self.fresh.max_age_ns * 1e-9
        # images that waited for their label map past max_age_s too: the node fell behind, the newest of them goes
        behind = self.pairer.take_stale("image", now - self.timeout_s - max_age_s) if max_age_s > 0 else []
        alone = self.pairer.take_stale("image", now - self.timeout_s)
        if behind and not alone:
            alone = [behind.pop()]
        if behind:
            self.stats.count("skipped", len(behind))
        for _, slot in alone:
            self.segment(slot["image"], None)
        if not self.pairer.pending:
            self.stale_timer.cancel()

    def segment(self, image_msg: Image, render: LabelMap | None) -> None:
        t0 = time.perf_counter()
        try:
            image = camera_image_rgb(image_msg)
            if self.aspect.refuses(image.shape[1], image.shape[0]):
                return
            image = self.rectify(image)
            labels = None if render is None else self.label_map(render, image.shape)
        except ValueError as e:
            self.stats.drop(self.get_logger(), f"frame dropped: {e}")
            return
        image = cv2.resize(image, self.size, interpolation=cv2.INTER_AREA)
        if labels is None:
            ids = self.image_only.segment([image])[0]
            self.stats.count("without_prior")
            self.stats.values["prior"] = f"image only: no label map within {self.timeout_s} s"
        else:
            ids = self.with_prior.segment([image], [labels])[0]
            self.stats.values["prior"] = "label map rendered at the refined pose"
        hdr = conv.header(image_msg.header.stamp, image_msg.header.frame_id)
        self.pub.publish(conv.image_to_msg(ids, "mono8", hdr))
        if self.color_pub.get_subscription_count():           # for viewers only: none, no blend
            color = DEFAULT_TABLE.colorize(ids)
            blended = cv2.addWeighted(color, self.alpha, image, 1 - self.alpha, 0.0)
            self.color_pub.publish(conv.image_to_msg(blended, "rgb8", hdr))
        self.stats.count("published")
        self.stats.processed((time.perf_counter() - t0) * 1e3)

    def label_map(self, render: LabelMap, image_shape: tuple[int, ...]) -> np.ndarray:
        labels = conv.msg_to_image(render.labels)
        if labels.ndim != 2 or render.labels.encoding != "mono8":
            raise ValueError(f"label map encoding {render.labels.encoding!r} (expected mono8)")
        h, w = image_shape[:2]
        if abs(w / h - labels.shape[1] / labels.shape[0]) > MAX_ASPECT_DIFFERENCE:
            raise ValueError(f"image {w}x{h} and label map {labels.shape[1]}x{labels.shape[0]} differ in aspect")
        if labels.shape[1::-1] != self.size:                   # another camera size: rescaled, nearest
            labels = cv2.resize(labels, self.size, interpolation=cv2.INTER_NEAREST)
        return labels


NODE = SegmenterNode   # for `dels3d stack --single-process`


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(SegmenterNode, args))


if __name__ == "__main__":
    main()
