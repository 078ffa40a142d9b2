"""Newest first: a node that falls behind sheds its backlog instead of working through it (a 100-deep queue at
5 frames/s held 20 s: issue 37). Two rules, both counted as `skipped` in /diagnostics, apart from bad input:
- newest_first: a frame input subscribes at depth 1, as image pipelines do, so one that comes while the node
  works replaces the one waiting; the replaced are counted from the gaps in the publisher's sequence numbers;
- max_age_s: an input that still waited longer than that since its publisher wrote it (the DDS source timestamp,
  on the wall clock the publisher and this node share on one machine) is skipped, so it holds for a replay's
  old stamps as for a live camera."""

from __future__ import annotations

import time
from collections.abc import Callable

from rclpy.qos import QoSProfile

from .diagnostics import DiagnosticGroup
from .runner import Param

FRESHNESS_PARAMS = (
    Param("max_age_s", 0.5, "a frame input (image, label map, camera_info) that waited longer than this since it "
                            "was published is skipped and counted (`skipped` in /diagnostics); 0: every input, "
                            "however late", (0.0, 3600.0)),
    Param("newest_first", True, "frame inputs queue at depth 1: one that comes while the node works replaces the "
                                "one waiting, so the node works on the newest (the replaced counted as `skipped`); "
                                "false: every input queues in order (offline work that wants each frame)"),
)
ALL_IN_ORDER_DEPTH = 100


class Freshness:
    """The newest-first rules of one diagnostics group: the frame inputs' QoS depth and their callbacks."""

    def __init__(self, params: dict, stats: DiagnosticGroup) -> None:
        self.max_age_ns, self.stats = int(float(params["max_age_s"]) * 1e9), stats
        self.depth = 1 if params["newest_first"] else ALL_IN_ORDER_DEPTH

    def qos(self, profile: QoSProfile) -> QoSProfile:
        """profile at the frame inputs' depth."""
        return QoSProfile(depth=self.depth, reliability=profile.reliability, durability=profile.durability)

    def stale(self, info: dict, key: str = "skipped") -> bool:
        """Whether the message waited over max_age_s since it was published (counted under key, with the age)."""
        if self.max_age_ns <= 0 or not info.get("source_timestamp"):
            return False
        age_ns = time.time_ns() - int(info["source_timestamp"])
        if age_ns <= self.max_age_ns:
            return False
        self.stats.count(key)
        self.stats.values["last_skipped_age_s"] = round(age_ns * 1e-9, 3)
        return True

    def only(self, callback: Callable, key: str = "skipped") -> Callable:
        """A two-argument callback for one subscription that counts under key the messages its queue replaced (a
        gap in the writer's sequence numbers) and the stale ones, and passes callback(msg) the fresh ones."""
        last: dict[bytes, int] = {}

        def fresh_only(msg, info) -> None:
            self._count_replaced(info, last, key)
            if not self.stale(info, key):
                callback(msg)
        return fresh_only

    def _count_replaced(self, info: dict, last: dict[bytes, int], key: str) -> None:
        number, gid = info.get("publication_sequence_number"), info.get("publisher_gid")
        if not number:           # a middleware that does not number its samples
            return
        writer = bytes(gid["data"]) if gid else b""
        before = last.get(writer)
        last[writer] = number
        if before is not None and number > before + 1:       # lower: the publisher started again
            self.stats.count(key, number - before - 1)
