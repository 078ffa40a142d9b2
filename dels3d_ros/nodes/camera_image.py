"""The camera image as a real driver sends it, for the nodes that read it (pose_cnn, segmenter): sensor_msgs/Image
in rgb8, bgr8, mono8 or a Bayer pattern (demosaiced), or sensor_msgs/CompressedImage (JPEG/PNG) on
`<topic>/compressed` (image_transport's name); every one becomes an RGB array, rectified with the last
camera_info's lens. The small part of cv_bridge, image_transport and image_proc this platform lacks, in one
place."""

from __future__ import annotations

import cv2
import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from ..core.distortion import remap
from . import conversions as conv
from .qos import CAMERA_RELIABILITY, camera_qos
from .runner import Param, StartupError

IMAGE_TOPIC = "/camera/image_raw"
# image_transport's names -> the message and the topic it comes on
TRANSPORTS = {"raw": (Image, IMAGE_TOPIC), "compressed": (CompressedImage, IMAGE_TOPIC + "/compressed")}
# ROS's Bayer names -> OpenCV's codes (OpenCV names the pattern from the second row and column: cv_bridge's table)
BAYER_TO_RGB = {"bayer_rggb8": cv2.COLOR_BayerBG2RGB, "bayer_bggr8": cv2.COLOR_BayerRG2RGB,
                "bayer_gbrg8": cv2.COLOR_BayerGR2RGB, "bayer_grbg8": cv2.COLOR_BayerGB2RGB}
ENCODINGS = ("rgb8", "bgr8", "mono8", *BAYER_TO_RGB)
COMPRESSED_FORMATS = ("jpeg", "jpg", "png")

CAMERA_IMAGE_PARAMS = (
    CAMERA_RELIABILITY,
    Param("image_transport", "raw", f"raw: sensor_msgs/Image on {IMAGE_TOPIC} ({', '.join(ENCODINGS)}); "
          f"compressed: sensor_msgs/CompressedImage (JPEG or PNG) on {IMAGE_TOPIC}/compressed"),
    Param("rectify", True, "rectify the images with /camera/camera_info's distortion (K, D -> P) as image_proc "
          "does; false: they are rectified already (image_rect)"),
    Param("camera_info_wait_s", 0.5, "at configure, how long to wait for /camera/camera_info to check the "
          "camera's aspect against the weights' (a camera not yet publishing is checked at its first frame), s",
          (0.0, 30.0)),
)
ASPECT_TOLERANCE = 0.02     # relative: 608x512 and 1216x1026 are one camera, 4:3 is another


class Rectifier:
    """The last camera_info's rectification; its maps are computed once per camera."""

    def __init__(self) -> None:
        self._camera = None          # (raw camera, lens, rectified camera) of the maps
        self._maps = None

    def on_camera_info(self, msg: CameraInfo) -> None:
        """Take a camera_info; ValueError (and the last one kept) when it is not a camera's."""
        camera = (*conv.msg_to_lens(msg), conv.msg_to_camera(msg))
        if camera != self._camera:
            raw, lens, rectified = camera
            self._maps = lens.rectify_maps(raw, rectified) if lens.distorted else None
            self._camera = camera

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        """The image rectified (unchanged without a distorted camera_info); ValueError for another size."""
        if self._maps is None:
            return rgb
        raw = self._camera[0]
        if rgb.shape[:2] != (raw.height, raw.width):
            raise ValueError(f"image {rgb.shape[1]}x{rgb.shape[0]}, but camera_info says {raw.width}x{raw.height}")
        return remap(rgb, self._maps)


class CameraHints:
    """Says what to set when the camera cannot reach this node: the image_transport, when nothing publishes the
    image topic it reads while the other transport's topic has a publisher (a car's bag often holds only the
    compressed one), until one of its own appears; camera_reliability, when a publisher offers a QoS its
    subscription cannot take (a best-effort driver and a reliable reader). Each is logged once and kept as a WARN
    in /diagnostics."""

    def __init__(self, node, transport: str, group, period_s: float = 2.0) -> None:
        self.node, self.group, self.transport = node, group, transport
        self.other = next(t for t in TRANSPORTS if t != transport)
        self.said: str | None = None          # the transport hint while it stands
        node.create_timer(period_s, self.check)

    def on_incompatible_qos(self, event) -> None:
        from rclpy.qos import qos_policy_name_from_kind

        why = (f"a publisher of {TRANSPORTS[self.transport][1]} offers a QoS this node cannot take (policy "
               f"{qos_policy_name_from_kind(event.last_policy_kind)}, {event.total_count} so far): camera drivers "
               "publish best_effort; set camera_reliability: best_effort (it takes either)")
        if event.total_count_change and event.total_count == event.total_count_change:
            self.node.get_logger().warning(why)
        self.group.count("incompatible_qos", event.total_count_change)
        self.group.set_condition(DiagnosticStatus.WARN, why)

    def check(self) -> None:
        mine, theirs = TRANSPORTS[self.transport][1], TRANSPORTS[self.other][1]
        others = self.node.count_publishers(theirs)
        if self.node.count_publishers(mine) or not others:
            if self.said and self.group.condition == (DiagnosticStatus.WARN, self.said):
                self.group.clear_condition()          # its own hint only, not a QoS one said since
            self.said = None
            return
        if not self.said:
            self.said = (f"nothing publishes {mine} (image_transport: {self.transport}), but {theirs} has {others} "
                         f"publisher(s): set image_transport: {self.other} (its params file, or `dels3d stack "
                         f"{self.node.get_name()}.image_transport:={self.other}`)")
            self.node.get_logger().warning(self.said)
            self.group.set_condition(DiagnosticStatus.WARN, self.said)


def subscribe_camera_image(node, params: dict, callback, drop, depth: int = 100, hints=None) -> Rectifier:
    """The camera image subscription (of that queue depth) the parameters ask for, and camera_info's when they
    rectify (a bad one goes to drop(why)); the Rectifier for the images. With a diagnostics group `hints`,
    CameraHints in it. StartupError naming a bad parameter."""
    try:
        qos = camera_qos(str(params["camera_reliability"]))
    except ValueError as e:
        raise StartupError(str(e)) from None
    transport = params["image_transport"]
    images = camera_qos(str(params["camera_reliability"]), depth)
    if transport not in TRANSPORTS:
        raise StartupError(f"parameter image_transport: {transport!r} (expected {' or '.join(TRANSPORTS)})")
    told = CameraHints(node, transport, hints) if hints is not None else None
    events = SubscriptionEventCallbacks(incompatible_qos=told.on_incompatible_qos) if told else None
    node.create_subscription(*TRANSPORTS[transport], callback, images, event_callbacks=events)
    rectifier = Rectifier()
    if params["rectify"]:
        def on_camera_info(msg: CameraInfo) -> None:
            try:
                rectifier.on_camera_info(msg)
            except ValueError as e:
                drop(f"camera_info dropped: {e}")
        # the images' QoS: a depth of 10 lost camera_infos while a loaded segmenter was segmenting
        node.create_subscription(CameraInfo, "/camera/camera_info", on_camera_info, qos)
    return rectifier


def aspect_mismatch(camera: tuple[int, int], trained: tuple[int, int], weights: str, train: str) -> str | None:
    """None when a camera of this size (width, height) fits weights trained at `trained`; else why not and the
    command (`train`, e.g. "dels3d train pose-cnn DATASET") that trains for it."""
    have, want = camera[0] / camera[1], trained[0] / trained[1]
    if abs(have - want) <= ASPECT_TOLERANCE * want:
        return None
    height = 2 * round(trained[0] / have / 2)
    return (f"camera {camera[0]}x{camera[1]} (aspect {have:.3f}) does not fit {weights}, trained at "
            f"{trained[0]}x{trained[1]} (aspect {want:.3f}): train for this camera with `{train} --size "
            f"{trained[0]}x{height}` (a dataset of its aspect) and set the renderer's output sizes to that aspect")


class CameraAspectGuard:
    """A camera whose aspect the weights were not trained for is refused as a whole: at configure when its
    camera_info is already there (StartupError), else at its first frame (one ERROR, then every frame counted)."""

    def __init__(self, node, params: dict, trained: tuple[int, int], weights: str, train: str, stats) -> None:
        from rclpy.wait_for_message import wait_for_message

        self.trained, self.weights, self.train, self.stats, self.node = trained, weights, train, stats, node
        self.refused: str | None = None
        wait_s = float(params["camera_info_wait_s"])
        if wait_s > 0:
            got, info = wait_for_message(CameraInfo, node, "/camera/camera_info", time_to_wait=wait_s,
                                         qos_profile=QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
            if got and info.width and info.height:
                why = aspect_mismatch((info.width, info.height), trained, weights, train)
                if why:
                    raise StartupError(why)

    def refuses(self, width: int, height: int) -> bool:
        """True for a frame of a refused camera (counted; said once, and kept as the node's ERROR)."""
        if self.refused is None:
            why = aspect_mismatch((width, height), self.trained, self.weights, self.train)
            if why is None:
                return False
            self.refused = why
            self.node.get_logger().error(f"camera refused: {why}")
            self.stats.set_condition(DiagnosticStatus.ERROR, f"camera refused: {why}")
        self.stats.count("refused_camera")
        return True


def check_camera_image(msg: Image | CompressedImage) -> None:
    """ValueError unless the message can be a camera image (cheap: nothing is decoded)."""
    if isinstance(msg, CompressedImage):
        if not any(f in msg.format.lower() for f in COMPRESSED_FORMATS):
            raise ValueError(f"compressed image format {msg.format!r} (expected JPEG or PNG)")
        if len(msg.data) == 0:
            raise ValueError("compressed image with no data")
        return
    conv.check_image(msg, ENCODINGS)


def check_frame_input(name: str, msg) -> None:
    """check_camera_image for a pairing node's inputs: the camera image ("image") or a LabelMap (mono8 labels)."""
    if name == "image":
        check_camera_image(msg)
    else:
        conv.check_image(msg.labels, ("mono8",))


def camera_image_rgb(msg: Image | CompressedImage) -> np.ndarray:
    """(H, W, 3) uint8 RGB; ValueError naming what is wrong (an encoding, data that does not decode)."""
    if isinstance(msg, CompressedImage):
        check_camera_image(msg)
        bgr = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"compressed image ({msg.format}, {len(msg.data)} bytes) does not decode")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    if msg.encoding not in ENCODINGS:
        raise ValueError(f"image encoding {msg.encoding!r} (expected one of {list(ENCODINGS)})")
    image = conv.msg_to_image(msg)
    if msg.encoding == "bgr8":
        return image[..., ::-1]
    if msg.encoding == "mono8":
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    if msg.encoding in BAYER_TO_RGB:
        return cv2.cvtColor(image, BAYER_TO_RGB[msg.encoding])
    return image
