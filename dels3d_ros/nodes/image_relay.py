"""image_relay: takes each camera image into numpy and publishes it again, as any node that works on
images must. `dels3d bench stack` runs it beside the graph: the floor of moving camera images between
Python processes over DDS."""

from __future__ import annotations

import sys
import time

from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image

from . import conversions as conv
from .diagnostics import Diagnostics
from .runner import GuardedNode, Param, declare_params, run_node

PARAMS = (
    Param("input", "/camera/image_raw", "image topic to take in"),
    Param("output", "/dels3d/image_relay", "topic the images go out on"),
    Param("queue_depth", 10, "history depth", (1, 10000)),
)


class ImageRelay(GuardedNode):
    def __init__(self) -> None:
        super().__init__("image_relay")
        p = declare_params(self, PARAMS)
        src, dst = p["input"], p["output"]
        qos = QoSProfile(depth=int(p["queue_depth"]), reliability=ReliabilityPolicy.RELIABLE)
        self.stats = Diagnostics(self).group("relay")
        self.pub = self.create_publisher(Image, dst, qos)
        self.create_subscription(Image, src, self.on_image, qos)

    def on_image(self, msg: Image) -> None:
        t0 = time.perf_counter()
        try:
            pixels = conv.msg_to_image(msg)
        except ValueError as e:
            self.stats.drop(self.get_logger(), f"image dropped: {e}")
            return
        self.pub.publish(conv.image_to_msg(pixels, msg.encoding, msg.header))
        self.stats.count("relayed")
        self.stats.processed((time.perf_counter() - t0) * 1e3)


NODE = ImageRelay   # for `dels3d stack --single-process`


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(ImageRelay, args))


if __name__ == "__main__":
    main()
