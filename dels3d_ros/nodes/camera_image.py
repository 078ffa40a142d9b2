"""The camera image as a real driver sends it, for the nodes that read it (pose_cnn, segmenter): sensor_msgs/Image
in rgb8, bgr8, mono8 or a Bayer pattern (demosaiced), or sensor_msgs/CompressedImage (JPEG/PNG) on
`<topic>/compressed` (image_transport's name); every one becomes an RGB array. The small part of cv_bridge and
image_transport this platform lacks, in one place."""

from __future__ import annotations

import cv2
import numpy as np
from sensor_msgs.msg import CompressedImage, Image

from . import conversions as conv
from .qos import CAMERA_RELIABILITY, camera_qos
from .runner import Param, StartupError

IMAGE_TOPIC = "/camera/image_raw"
# ROS's Bayer names -> OpenCV's codes (OpenCV names the pattern from the second row and column: cv_bridge's table)
BAYER_TO_RGB = {"bayer_rggb8": cv2.COLOR_BayerBG2RGB, "bayer_bggr8": cv2.COLOR_BayerRG2RGB,
                "bayer_gbrg8": cv2.COLOR_BayerGR2RGB, "bayer_grbg8": cv2.COLOR_BayerGB2RGB}
ENCODINGS = ("rgb8", "bgr8", "mono8", *BAYER_TO_RGB)
COMPRESSED_FORMATS = ("jpeg", "jpg", "png")

CAMERA_IMAGE_PARAMS = (
    CAMERA_RELIABILITY,
    Param("image_transport", "raw", f"raw: sensor_msgs/Image on {IMAGE_TOPIC} ({', '.join(ENCODINGS)}); "
          f"compressed: sensor_msgs/CompressedImage (JPEG or PNG) on {IMAGE_TOPIC}/compressed"),
)


def subscribe_camera_image(node, params: dict, callback):
    """The camera image subscription the parameters ask for; StartupError naming a bad one."""
    try:
        qos = camera_qos(str(params["camera_reliability"]))
    except ValueError as e:
        raise StartupError(str(e)) from None
    transport = params["image_transport"]
    if transport == "raw":
        return node.create_subscription(Image, IMAGE_TOPIC, callback, qos)
    if transport == "compressed":
        return node.create_subscription(CompressedImage, IMAGE_TOPIC + "/compressed", callback, qos)
    raise StartupError(f"parameter image_transport: {transport!r} (expected raw or compressed)")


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
