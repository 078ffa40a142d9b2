"""Newest first: a frame input that waited in the node's queue longer than `max_age_s` is skipped, not worked on,
so a node that falls behind sheds its backlog instead of working through it (a 100-deep queue at 5 frames/s held
20 s: issue 37). Its age is the time since its publisher wrote it (the DDS source timestamp, on the wall clock
the publisher and this node share on one machine), so it holds for a replay's old stamps as for a live camera."""

from __future__ import annotations

import time
from collections.abc import Callable

from .diagnostics import DiagnosticGroup
from .runner import Param

FRESHNESS_PARAMS = (
    Param("max_age_s", 0.5, "a frame input (image, label map, camera_info) that waited longer than this since it "
                            "was published is skipped and counted (`skipped` in /diagnostics): the node works on "
                            "the newest; 0: every input, however late", (0.0, 3600.0)),
)


class Freshness:
    """stale(info) for the message info rclpy passes a two-argument callback."""

    def __init__(self, max_age_s: float, stats: DiagnosticGroup) -> None:
        self.max_age_ns, self.stats = int(max_age_s * 1e9), stats

    def stale(self, info: dict) -> bool:
        """Whether the message waited over max_age_s since it was published (counted as skipped, with the age)."""
        if self.max_age_ns <= 0 or not info.get("source_timestamp"):
            return False
        age_ns = time.time_ns() - int(info["source_timestamp"])
        if age_ns <= self.max_age_ns:
            return False
        self.stats.count("skipped")
        self.stats.values["last_skipped_age_s"] = round(age_ns * 1e-9, 3)
        return True

    def only(self, callback: Callable) -> Callable:
        """A two-argument subscription callback that passes callback(msg) the fresh messages only."""
        return lambda msg, info: None if self.stale(info) else callback(msg)
