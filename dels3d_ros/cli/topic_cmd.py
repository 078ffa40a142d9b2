"""`dels3d topic list | hz | echo`: what `ros2 topic` does, which has no PyPI wheel."""

from __future__ import annotations

import argparse
import array
import time

import numpy as np


def add_parser(sub) -> None:
    p = sub.add_parser("topic", help="list topics, measure their rate, print messages (ros2 topic is not on PyPI)",
                       description="Inspect the running graph (export the ROS_DOMAIN_ID a `dels3d demo` printed).")
    tsub = p.add_subparsers(dest="topic_command", required=True, metavar="ACTION")
    ls = tsub.add_parser("list", help="topics with their types and publisher / subscriber counts")
    ls.add_argument("--wait", type=float, default=3.0, help="seconds of discovery before listing (default %(default)s)")
    ls.set_defaults(func=cmd_list)
    hz = tsub.add_parser("hz", help="message rate and bandwidth of a topic")
    hz.add_argument("topic")
    hz.add_argument("--duration", type=float, default=5.0, help="seconds to measure")
    hz.set_defaults(func=cmd_hz)
    echo = tsub.add_parser("echo", help="print messages of a topic (long arrays shortened)")
    echo.add_argument("topic")
    echo.add_argument("--count", type=int, default=1, help="messages to print (0: until Ctrl-C)")
    echo.add_argument("--max-items", type=int, default=8, help="array items shown before '...'")
    echo.add_argument("--timeout", type=float, default=30.0, help="give up after this many seconds without one")
    echo.set_defaults(func=cmd_echo)


class _Graph:
    """A node of this process, spun on demand."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        rclpy.init()
        self.node = rclpy.create_node("dels3d_topic")
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)

    def spin_for(self, seconds: float, until=lambda: False) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not until():
            self.ex.spin_once(timeout_sec=0.05)

    def subscribe(self, topic: str, callback, raw: bool, wait: float) -> bool:
        """Subscribe once the topic's type is known (QoS matching its publishers); False if it never shows up."""
        from ..nodes.bag_replay import message_class
        from ..nodes.qos import matching_publishers

        types: dict[str, list[str]] = {}

        def discovered() -> bool:
            types.update(self.node.get_topic_names_and_types())
            return topic in types

        self.spin_for(wait, discovered)
        if topic not in types:
            return False
        self.node.create_subscription(message_class(types[topic][0]), topic, callback,
                                      matching_publishers(self.node, topic, 100), raw=raw)
        return True

    def close(self) -> None:
        import rclpy

        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown()


def cmd_list(args: argparse.Namespace) -> int:
    g = _Graph()
    try:
        g.spin_for(args.wait)
        for topic, types in sorted(g.node.get_topic_names_and_types()):
            print(f"{topic} [{', '.join(types)}] {g.node.count_publishers(topic)} pub, "
                  f"{g.node.count_subscribers(topic)} sub")
    finally:
        g.close()
    return 0


def cmd_hz(args: argparse.Namespace) -> int:
    g = _Graph()
    arrivals: list[tuple[float, int]] = []
    try:
        if not g.subscribe(args.topic, lambda d: arrivals.append((time.perf_counter(), len(d))), True, 10.0):
            print(f"error: topic {args.topic} did not appear within 10 s")
            return 1
        g.spin_for(args.duration)
    finally:
        g.close()
    if len(arrivals) < 2:
        print(f"{args.topic}: {len(arrivals)} message(s) in {args.duration:g} s")
        return 1
    t = np.array([a[0] for a in arrivals])
    gaps = np.diff(t)
    print(f"{args.topic}: {1 / gaps.mean():.2f} Hz over {len(arrivals)} messages (gaps min {gaps.min() * 1e3:.1f} "
          f"max {gaps.max() * 1e3:.1f} ms), {sum(a[1] for a in arrivals) / (t[-1] - t[0]) / 1e6:.2f} MB/s")
    return 0


def to_plain(msg, max_items: int = 8):
    """A ROS message as nested dicts and lists, arrays cut after max_items (for printing)."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {name: to_plain(getattr(msg, name), max_items) for name in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple, array.array, np.ndarray, bytes)):
        items = [to_plain(v, max_items) for v in list(msg[:max_items])]
        return items + [f"... ({len(msg)} items)"] if len(msg) > max_items else items
    return msg.item() if isinstance(msg, np.generic) else msg


def cmd_echo(args: argparse.Namespace) -> int:
    import yaml

    g = _Graph()
    seen = []

    def show(msg) -> None:
        seen.append(1)
        print(yaml.safe_dump(to_plain(msg, args.max_items), sort_keys=False, width=120).rstrip() + "\n---", flush=True)

    try:
        if not g.subscribe(args.topic, show, False, args.timeout):
            print(f"error: topic {args.topic} did not appear within {args.timeout:g} s")
            return 1
        start = time.monotonic()
        while args.count <= 0 or len(seen) < args.count:
            before = len(seen)
            g.spin_for(args.timeout, lambda b=before: len(seen) > b)
            if len(seen) == before:
                print(f"error: no message on {args.topic} for {args.timeout:g} s "
                      f"({len(seen)} in {time.monotonic() - start:.0f} s)")
                return 1
    finally:
        g.close()
    return 0
