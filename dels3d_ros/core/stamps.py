"""ROS time stamps as integer nanoseconds, the key that pairs messages across topics."""

from __future__ import annotations


def stamp_ns(stamp) -> int:
    """builtin_interfaces/Time (rclpy's or rosbags') as nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def split_ns(ns: int) -> tuple[int, int]:
    """Nanoseconds as (sec, nanosec), the fields of builtin_interfaces/Time."""
    return divmod(int(ns), 1_000_000_000)
