"""recorder: records chosen topics, as received (serialized), into a rosbag2/MCAP directory that the
rosbags and mcap readers open. SIGINT or SIGTERM finalises the file; nothing received is lost."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ..core.bags import BagSink, typestore_with
from .diagnostics import Diagnostics
from .runner import GuardedNode, Param, StartupError, declare_params, run_node
from .topic_tap import TopicTap


def interface_msg_dirs() -> list[Path]:
    """msg/ folders of the project's interface package, so its types get schemas in the bag."""
    try:
        from ament_index_python.packages import get_package_share_directory

        return [Path(get_package_share_directory("dels3d_msgs")) / "msg"]
    except (LookupError, ValueError, OSError):
        return []


PARAMS = (
    Param("output", "", "rosbag2 directory to create"),
    Param("topics", [""], "topics to record"),
    Param("queue_depth", 100, "subscription history depth", (1, 10000)),
)


class Recorder(GuardedNode):
    def __init__(self) -> None:
        super().__init__("recorder")

        p = declare_params(self, PARAMS)
        out, self.wanted, depth = p["output"], [t for t in p["topics"] if t], int(p["queue_depth"])
        if not out or not self.wanted:
            raise StartupError("recorder: parameters output and topics are required")
        try:
            self.sink = BagSink(Path(out), typestore_with(interface_msg_dirs()))
        except (FileExistsError, OSError) as e:
            raise StartupError(f"recorder: parameter output={out!r}: {e}") from None
        self.stats = Diagnostics(self).group("recording")
        self.tap = TopicTap(self, self.wanted, depth, self._write, self._subscribed, self.stats)

    def _subscribed(self, topic: str, msgtype: str, qos) -> None:
        self.get_logger().info(f"recording {topic} ({msgtype}, {qos.reliability.name.lower()}, "
                               f"{qos.durability.name.lower()})")

    def _write(self, topic: str, msgtype: str, data: bytes, _writer: bytes) -> None:
        self.sink.write(topic, msgtype, self.get_clock().now().nanoseconds, data)
        self.stats.count(topic)

    def destroy_node(self) -> None:
        if not hasattr(self, "sink"):       # it never started (rclpy destroys it at shutdown all the same)
            return super().destroy_node()
        self.sink.close()
        # plain print: after Ctrl-C the ROS context (and /rosout) is already gone
        print(f"[recorder] wrote {self.sink.path}: {self.sink.counts}", file=sys.stderr)
        super().destroy_node()


def wait_for_recorded(expected: int, topics: list[str], quiet_s: float,
                      timeout_s: float = 600.0) -> tuple[dict[str, int], dict[str, dict[str, str]]]:
    """Until the recorder's /diagnostics say it wrote `expected` messages of every topic, or its counts stood still
    for quiet_s (or timeout_s passed): the last counts it said, and every node's last /diagnostics (status name ->
    its values), which say where anything missing went."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("recording_watch", context=context)
    counts: dict[str, int] = dict.fromkeys(topics, 0)
    statuses: dict[str, dict[str, str]] = {}
    changed = [time.monotonic()]

    def on_diagnostics(msg: DiagnosticArray) -> None:
        for status in msg.status:
            statuses[status.name] = {kv.key: kv.value for kv in status.values}
        now = {t: int(n) for t, n in statuses.get("recorder: recording", {}).items() if t in counts}
        if any(n != counts[t] for t, n in now.items()):
            counts.update(now)
            changed[0] = time.monotonic()
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 50)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    deadline = time.monotonic() + timeout_s
    try:
        while (min(counts.values()) < expected and time.monotonic() - changed[0] < quiet_s
               and time.monotonic() < deadline):
            executor.spin_once(timeout_sec=0.1)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return counts, statuses


NODE = Recorder   # for `dels3d stack --single-process`


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(Recorder, args))


if __name__ == "__main__":
    main()
