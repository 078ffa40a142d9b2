"""ROS time stamps as integer nanoseconds, the key that pairs messages across topics."""

from __future__ import annotations

import struct


def stamp_ns(stamp) -> int:
    """builtin_interfaces/Time (rclpy's or rosbags') as nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def split_ns(ns: int) -> tuple[int, int]:
    """Nanoseconds as (sec, nanosec), the fields of builtin_interfaces/Time."""
    return divmod(int(ns), 1_000_000_000)


def serialized_header_stamp_ns(data: bytes) -> int:
    """The header stamp of a serialized (CDR) message that begins with a std_msgs/Header (images, poses, label
    maps), read without deserializing the rest (an image's megabyte)."""
    if len(data) < 12 or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError(f"not a CDR message with a header ({len(data)} bytes, encapsulation {bytes(data[:2])!r})")
    sec, nanosec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)
    return sec * 1_000_000_000 + nanosec
