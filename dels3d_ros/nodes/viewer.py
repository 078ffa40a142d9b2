"""viewer: the running graph's topics served over the Foxglove WebSocket protocol (foxglove-sdk), so the
Foxglove app shows the stack live (RViz has no wheel here). Messages go out as they travel, CDR with their
ros2msg schemas; label maps are also sent colourised, as sensor_msgs/Image on <topic>/color."""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import foxglove
from dels3d_msgs.msg import LabelMap
from foxglove.websocket import ServerListener
from rclpy.qos import DurabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message

from ..core.bags import typestore_with
from ..core.labels import DEFAULT_TABLE
from . import conversions as conv
from .diagnostics import Diagnostics
from .recorder import interface_msg_dirs
from .runner import GuardedNode, Param, StartupError, declare_params, run_node
from .topic_tap import TopicTap

# a Foxglove layout for the graph's topics (Layouts -> Import from file)
LAYOUT = Path(__file__).resolve().parent / "foxglove_layout.json"
LABEL_MAP = "dels3d_msgs/msg/LabelMap"
RESEND_DELAY_S = 0.2
IMAGE = "sensor_msgs/msg/Image"
DEFAULT_TOPICS = ["/camera/image_raw", "/gnss_imu/pose", "/ground_truth/pose", "/dels3d/pose/cnn",
                  "/dels3d/pose/refined", "/dels3d/path/refined", "/dels3d/render/coarse", "/dels3d/render/refined",
                  "/dels3d/segmentation/color", "/dels3d/map/points", "/diagnostics", "/tf", "/tf_static"]

PARAMS = (
    Param("host", "127.0.0.1", "address the WebSocket server listens on (0.0.0.0: every interface)"),
    Param("port", 8765, "WebSocket port (Foxglove: Open connection -> ws://HOST:PORT); 0 picks a free one",
          (0, 65535)),
    Param("topics", DEFAULT_TOPICS, "topics served (each once its type is on the graph)"),
    Param("queue_depth", 10, "subscription history depth", (1, 10000)),
)


class LatchedResend(ServerListener):
    """A latched topic's last message from each of its publishers (the map cloud, /tf_static), sent again to a
    client that subscribes after it went out, as a late ROS subscriber gets it."""

    def __init__(self, channels: dict[str, foxglove.Channel], now_ns: Callable[[], int]) -> None:
        self.channels, self.now_ns = channels, now_ns
        self.last: dict[str, dict[bytes, tuple[float, bytes]]] = {}     # topic -> writer -> (when, message)

    def keep(self, topic: str, writer: bytes, data: bytes) -> None:
        if topic in self.last:
            self.last[topic][writer] = (time.monotonic(), data)

    def on_subscribe(self, client, channel) -> None:      # on the server's thread
        # a moment later: foxglove-sdk calls this before the client's subscription is registered (its PR 533),
        # and a message logged now can miss the client
        threading.Timer(RESEND_DELAY_S, self._resend, args=(channel.topic, time.monotonic())).start()

    def _resend(self, topic: str, subscribed_at: float) -> None:
        # only what the client cannot have had: a writer's newer message since went to it live
        for when, data in list(self.last.get(topic, {}).values()):
            if when <= subscribed_at:
                self.channels[topic].log(data, log_time=self.now_ns())


class Viewer(GuardedNode):
    def __init__(self) -> None:
        super().__init__("viewer")
        p = declare_params(self, PARAMS)
        self.typestore = typestore_with(interface_msg_dirs())
        self.fox = foxglove.Context()
        self.channels: dict[str, foxglove.Channel] = {}
        self.latched = LatchedResend(self.channels, lambda: self.get_clock().now().nanoseconds)
        try:
            self.server = foxglove.start_server(name="dels3d", host=p["host"], port=int(p["port"]),
                                                context=self.fox, server_listener=self.latched)
        except Exception as e:        # the SDK raises its own error types for a taken port or a bad address
            raise StartupError(f"viewer: cannot serve on {p['host']}:{p['port']}: {e}") from None
        self.stats = Diagnostics(self).group("viewer")
        self.tap = TopicTap(self, [t for t in p["topics"] if t], int(p["queue_depth"]), self.forward, self.advertise,
                            self.stats)
        self.get_logger().info(f"serving on ws://{p['host']}:{self.server.port} (Foxglove: Open connection; "
                               f"a layout for these topics: {LAYOUT})")

    def _channel(self, topic: str, msgtype: str) -> foxglove.Channel:
        text, _ = self.typestore.generate_msgdef(msgtype, ros_version=2)
        schema = foxglove.Schema(name=msgtype, encoding="ros2msg", data=text.encode())
        return foxglove.Channel(topic, schema=schema, message_encoding="cdr", context=self.fox)

    def advertise(self, topic: str, msgtype: str, qos) -> None:
        if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL:
            self.latched.last[topic] = {}
        self.channels[topic] = self._channel(topic, msgtype)
        if msgtype == LABEL_MAP:
            self.channels[topic + "/color"] = self._channel(topic + "/color", IMAGE)

    def forward(self, topic: str, msgtype: str, data: bytes, writer: bytes) -> None:
        now = self.get_clock().now().nanoseconds
        self.latched.keep(topic, writer, bytes(data))
        self.channels[topic].log(bytes(data), log_time=now)
        self.stats.count("forwarded")
        if msgtype == LABEL_MAP and self.channels[topic + "/color"].has_sinks():     # only when someone looks
            msg = deserialize_message(bytes(data), LabelMap)
            try:
                color = DEFAULT_TABLE.colorize(conv.msg_to_image(msg.labels))
            except ValueError as e:
                self.stats.count("dropped")
                self.get_logger().warning(f"{topic}: label map dropped: {e}", throttle_duration_sec=5.0)
                return
            image = conv.image_to_msg(color, "rgb8", msg.header)
            self.channels[topic + "/color"].log(serialize_message(image), log_time=now)

    def destroy_node(self) -> None:
        if hasattr(self, "server"):
            self.server.stop()
        super().destroy_node()


NODE = Viewer   # for `dels3d stack --single-process`


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(Viewer, args))


if __name__ == "__main__":
    main()
