"""This process as the car: a drive bag's frames (image, camera_info, GPS/IMU pose, as serialized in the bag)
published into the graph, and the graph's outputs collected by header stamp with their arrival times. What
`dels3d bench stack` and `dels3d eval outage` drive the graph with."""

from __future__ import annotations

import struct
import threading
import time
from pathlib import Path

from ..core.bags import BagSource

# the image first: latency starts there (after the mounting, which only the first frame carries)
INPUTS = ["/tf_static", "/camera/image_raw", "/camera/image_raw/compressed", "/camera/camera_info",
          "/gnss_imu/pose", "/vehicle/twist"]


def cdr_stamp_ns(data: bytes) -> int:
    """Header stamp of a serialized message that starts with a std_msgs/Header (after the 4-byte CDR header)."""
    sec, nanosec = struct.unpack_from("<iI", data, 4)
    return sec * 10**9 + nanosec


def restamped(data: bytes, stamp: int) -> bytes:
    """A serialized message that starts with a std_msgs/Header, its stamp replaced."""
    out = bytearray(data)
    struct.pack_into("<iI", out, 4, *divmod(stamp, 10**9))
    return bytes(out)


LOOP_OFFSET_NS = 1000 * 10**9     # each loop of a drive under stamps of its own; the jump restarts the GRU


def looped(frames: list[dict], k: int) -> tuple[dict, int]:
    """The k-th frame of the drive played in a loop, and its stamp in that loop."""
    loop, f = divmod(k, len(frames))
    return frames[f], frames[f]["stamp"] + loop * LOOP_OFFSET_NS


CAMERA_TOPICS = ("/camera/image_raw", "/camera/image_raw/compressed", "/camera/camera_info")


def load_frames(bag: Path, count: int = 0, topics: list[str] = INPUTS) -> list[dict]:
    """The bag's messages on those of `topics` it has, grouped by camera frame: [{"stamp" (its log time),
    "msgs": [(topic, data)], "types": {topic: type}}]. A message of another sensor (a GPS/IMU on its own
    clock) goes with the last frame before it, those before the first frame with the first: a frame then
    carries the pose just after it, and plays without waiting for the next frame."""
    source = BagSource(bag)
    topics = [t for t in topics if t in source.topics]       # a drive without odometry plays without it
    frames: list[dict] = []
    before_first: list[tuple[str, bytes]] = []
    types: dict[str, str] = {}
    for m in source.messages(topics):
        types[m.topic] = m.msgtype
        if m.topic in CAMERA_TOPICS and (not frames or frames[-1]["stamp"] != m.log_time_ns):
            frames.append({"stamp": m.log_time_ns, "msgs": before_first if not frames else [], "types": types})
        (frames[-1]["msgs"] if frames else before_first).append((m.topic, m.data))
    frames = frames[:count] if count else frames
    for f in frames:
        f["msgs"].sort(key=lambda tm: topics.index(tm[0]))      # stable: each sensor's own order is kept
    return frames


class DrivePlayer:
    """Publishers for the frames' topics; outputs (topic -> message class) kept by stamp with arrival times
    (time.perf_counter_ns), and raw unless keep_data is False (a long run keeps only the times)."""

    def __init__(self, frames: list[dict], outputs: dict[str, type], name: str = "drive_player",
                 keep_data: bool = True) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions

        from .bag_replay import message_class
        from .qos import LATCHED

        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)    # Ctrl-C / SIGTERM stay the command's
        self.node = rclpy.create_node(name)
        qos = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
        types = {t: m for f in frames[:1] for t, m in f["types"].items()}      # every frame's: the bag's
        self.pubs = {t: self.node.create_publisher(message_class(m), t, LATCHED if t == "/tf_static" else qos)
                     for t, m in types.items()}
        self.arrived: dict[str, dict[int, float]] = {t: {} for t in outputs}
        self.data: dict[str, dict[int, bytes]] = {t: {} for t in outputs}
        self.keep_data = keep_data
        for topic, cls in outputs.items():
            self.node.create_subscription(cls, topic, lambda d, t=topic: self._keep(t, d), qos, raw=True)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._spin = threading.Thread(target=self.executor.spin, daemon=True)
        self._spin.start()

    def _keep(self, topic: str, data: bytes) -> None:
        stamp = cdr_stamp_ns(data)
        self.arrived[topic].setdefault(stamp, time.perf_counter_ns())
        if self.keep_data:
            self.data[topic].setdefault(stamp, bytes(data))

    def publish(self, frame: dict, stamp: int | None = None, skip: tuple[str, ...] = ()) -> None:
        """The frame's messages; under `stamp`, each moved as much as the frame (another sensor's stamps keep
        their offset from the camera's)."""
        shift = 0 if stamp is None else stamp - frame["stamp"]
        for topic, data in frame["msgs"]:
            if topic not in skip:
                self.pubs[topic].publish(restamped(data, cdr_stamp_ns(data) + shift) if shift else data)

    def warm_up(self, frame: dict, timeout_s: float = 120.0) -> None:
        """Publish `frame` once a second, each time under a stamp of its own, until every output has answered one
        (every link matched, the first tiles loaded), then forget the answers; RuntimeError after timeout_s.
        A repeat under the same stamp would not do: the pose CNN answers a stamp once (a repeat is late), and an
        answer published before our subscription matched is gone."""
        base = frame["stamp"] - 1000 * 10**9
        sent: list[int] = []
        deadline = time.monotonic() + timeout_s
        while not all(any(s in times for s in sent) for times in self.arrived.values()):
            if time.monotonic() > deadline:
                missing = [t for t, times in self.arrived.items() if not any(s in times for s in sent)]
                raise RuntimeError(f"the graph gave no {', '.join(missing)} for a warm-up frame in {timeout_s:g} s")
            sent.append(base + len(sent) * 10**8)          # 0.1 s apart: forward in time, no GRU reset
            self.publish(frame, sent[-1])
            time.sleep(1.0)
        time.sleep(2.0)             # the warm-up's repeats drain
        self.clear()

    def clear(self) -> None:
        for store in (*self.arrived.values(), *self.data.values()):
            store.clear()

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self._spin.join(5.0)        # a thread still in the executor at exit aborts the process (std::terminate)
        self.node.destroy_node()
        rclpy.try_shutdown()
