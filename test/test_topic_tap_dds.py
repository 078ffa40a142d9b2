"""`dels3d record` and the viewer take every publisher of a topic, whatever its QoS and whenever it appears: a
best-effort camera after the graph's own subscriptions, reliable and latched publishers, and a topic whose
publishers mix them (the subscription made again, nothing lost or doubled on the way)."""

import json
import re
import signal
import struct
import subprocess
import sys
import threading
import time

import pytest
import rclpy
from node_process import NodeProcess, spin_until
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Image
from std_msgs.msg import String
from test_viewer import _advertised
from websockets.sync.client import connect

from dels3d_ros.core.bags import BagSource
from dels3d_ros.launch.processes import ros_env, stop
from dels3d_ros.nodes.qos import LATCHED

pytestmark = pytest.mark.graph

TYPES = {"/camera/image_raw": Image, "/tap/reliable": String, "/tap/latched": String, "/tap/mix": String}
N = 20


def tagged(topic: str, tag: str):
    if TYPES[topic] is Image:
        msg = Image(height=1, width=1, encoding="mono8", step=1, data=[7])
        msg.header.frame_id = tag
        return msg
    return String(data=tag)


def tag_of(topic: str, data: bytes) -> str:
    msg = deserialize_message(bytes(data), TYPES[topic])
    return msg.header.frame_id if TYPES[topic] is Image else msg.data


class Client:
    """A Foxglove WebSocket client subscribed to every channel of `topics`, receiving on a thread."""

    def __init__(self, port: int, topics: list[str]) -> None:
        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=10)
        channels = _advertised(self.ws, topics)
        assert set(topics) <= set(channels), channels
        self.by_sub = dict(enumerate(topics, start=1))
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": k, "channelId": channels[t]["id"]} for k, t in self.by_sub.items()]}))
        self.got: dict[str, list[str]] = {t: [] for t in topics}
        self.thread = threading.Thread(target=self._receive, daemon=True)
        self.thread.start()

    def _receive(self) -> None:
        try:
            for msg in self.ws:
                if isinstance(msg, bytes) and msg[0] == 1:          # opcode 1: a message data frame
                    sub_id, _log_time = struct.unpack_from("<IQ", msg, 1)
                    topic = self.by_sub[sub_id]
                    self.got[topic].append(tag_of(topic, msg[13:]))
        except Exception:      # the connection closed at the end of the test
            pass


def test_record_and_view_take_best_effort_reliable_latched_and_mixed_publishers_once_each(tmp_path):
    rclpy.init()
    node = rclpy.create_node("tap_test")
    # the graph's own camera subscriptions (renderer, pose_cnn, segmenter: best effort) put the topic on the graph
    # before any camera publishes: the tap used to subscribe reliable then, for good, and never got a frame
    node.create_subscription(Image, "/camera/image_raw", lambda _m: None, qos_profile_sensor_data)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    topics = list(TYPES)
    rec = subprocess.Popen([sys.executable, "-m", "dels3d_ros.cli", "record", *topics, "--out", str(tmp_path / "r")],
                           env=ros_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    rec_lines: list[str] = []
    threading.Thread(target=lambda: rec_lines.extend(rec.stdout), daemon=True).start()
    viewer = NodeProcess("viewer", {"port": 0, "topics": json.dumps(topics)})
    client = None
    sent: dict[str, list[str]] = {t: [] for t in topics}

    def publish(pub, topic: str, tag: str) -> None:
        pub.publish(tagged(topic, tag))
        sent[topic].append(tag)
        ex.spin_once(timeout_sec=0.02)
    try:
        assert viewer.wait_for("serving on ws://"), viewer.output
        assert spin_until(ex, lambda: {"recorder", "viewer"} <= set(node.get_node_names()), 30), "".join(rec_lines)
        spin_until(ex, lambda: False, 1.0)      # several discoveries with the camera topic and no publisher
        camera = node.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
        reliable = node.create_publisher(String, "/tap/reliable", 100)
        latched = node.create_publisher(String, "/tap/latched", LATCHED)
        mix_reliable = node.create_publisher(String, "/tap/mix", 100)
        publish(latched, "/tap/latched", "before")          # before the tap subscribed: latched, so still recorded
        pubs = {"/camera/image_raw": camera, "/tap/reliable": reliable, "/tap/latched": latched,
                "/tap/mix": mix_reliable}
        # every publisher matched by both taps (and the camera by the graph's subscription) before it sends
        assert spin_until(ex, lambda: all(p.get_subscription_count() >= 2 + (t == "/camera/image_raw")
                                          for t, p in pubs.items()), 30), ("".join(rec_lines), viewer.output)
        port = int(re.search(r"serving on ws://[\d.]+:(\d+)", viewer.output).group(1))
        client = Client(port, topics)
        # until the viewer sends the client something of each topic: its subscriptions are registered
        # asynchronously, and a message before that does not reach it
        j, deadline = 0, time.monotonic() + 30
        while not all(client.got[t] for t in topics):
            assert time.monotonic() < deadline, (client.got, viewer.output)
            for topic, pub in pubs.items():
                publish(pub, topic, f"warm-up {j}")
            j += 1
        for i in range(N):
            for topic, pub in pubs.items():
                publish(pub, topic, f"{i}")
        # a best-effort publisher joins the reliable one on /tap/mix: both taps subscribe again, best effort,
        # while the reliable one keeps sending
        mix_best_effort = node.create_publisher(String, "/tap/mix", qos_profile_sensor_data)
        i, deadline = N, time.monotonic() + 30
        while not (mix_best_effort.get_subscription_count() >= 2 and "subscribed again" in viewer.output
                   and any("subscribed again" in line for line in rec_lines)):
            assert time.monotonic() < deadline, ("".join(rec_lines), viewer.output)
            publish(mix_reliable, "/tap/mix", f"{i}")
            i += 1
        for k in range(N):                               # the handover's overlap, then the new one alone
            publish(mix_reliable, "/tap/mix", f"{i + k}")
            publish(mix_best_effort, "/tap/mix", f"b{k}")
        spin_until(ex, lambda: all(len(client.got[t]) >= len(sent[t]) - j for t in topics), 20)
    finally:
        rec.send_signal(signal.SIGINT)
        rec.wait(30)
        if client is not None:
            client.ws.close()
        stop(viewer.p)
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown()
    rec_out = "".join(rec_lines)
    assert rec.returncode == 0, rec_out
    assert re.search(r"recording /camera/image_raw \(sensor_msgs/msg/Image, best_effort", rec_out), rec_out
    assert re.search(r"recording /tap/latched \(std_msgs/msg/String, reliable, transient_local", rec_out), rec_out
    recorded = {t: [] for t in topics}
    for m in BagSource(tmp_path / "r").messages():
        recorded[m.topic].append(tag_of(m.topic, m.data))
    # every message once (two publishers interleave on /tap/mix); the client everything after the warm-up once,
    # and not the latched "before": newer messages of its publisher had reached it (a late ROS subscriber of a
    # depth-1 latched topic would not get it either)
    for topic in topics:
        assert sorted(recorded[topic]) == sorted(sent[topic]), (topic, recorded[topic], rec_out)
        viewed = [tag for tag in client.got[topic] if not tag.startswith("warm-up")]
        expected = [tag for tag in sent[topic] if not tag.startswith("warm-up") and tag != "before"]
        assert sorted(viewed) == sorted(expected), (topic, client.got[topic], viewer.output)
