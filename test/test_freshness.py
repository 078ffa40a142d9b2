"""Newest first (nodes/freshness.py): what a node skips is counted, by the writer's sequence numbers and the age."""

import time

from dels3d_ros.nodes.diagnostics import DiagnosticGroup
from dels3d_ros.nodes.freshness import ALL_IN_ORDER_DEPTH, Freshness


def info(number: int, writer: bytes = b"a", age_s: float = 0.0) -> dict:
    return {"publication_sequence_number": number, "publisher_gid": {"data": writer},
            "source_timestamp": time.time_ns() - int(age_s * 1e9)}


def test_messages_the_depth_one_queue_replaced_are_counted_per_writer_and_a_restarted_writer_is_not():
    stats = DiagnosticGroup("pose_cnn")
    fresh = Freshness({"max_age_s": 0.5, "newest_first": True}, stats)
    got = []
    callback = fresh.only(got.append)
    for number, writer in ((1, b"a"), (2, b"a"), (5, b"a"), (1, b"b"), (4, b"b"), (6, b"a"), (1, b"a"), (2, b"a")):
        callback(number, info(number, writer))
    assert fresh.depth == 1 and len(got) == 8
    assert stats.values["skipped"] == 2 + 2 + 0        # a: 3-4, b: 2-3; a's 1 after 6 is a writer started again


def test_a_message_older_than_max_age_is_skipped_and_counted_under_its_key_but_max_age_zero_keeps_all():
    stats = DiagnosticGroup("segmenter")
    fresh = Freshness({"max_age_s": 0.3, "newest_first": False}, stats)
    got = []
    callback = fresh.only(got.append, "skipped_label_maps")
    callback("old", info(1, age_s=1.0))
    callback("new", info(2, age_s=0.01))
    assert got == ["new"] and stats.values == {"skipped_label_maps": 1, "last_skipped_age_s": stats.values[
        "last_skipped_age_s"]} and stats.values["last_skipped_age_s"] >= 1.0
    assert fresh.depth == ALL_IN_ORDER_DEPTH
    every = Freshness({"max_age_s": 0.0, "newest_first": False}, DiagnosticGroup("renderer"))
    assert not every.stale(info(1, age_s=100.0))


def test_a_middleware_without_sequence_numbers_counts_nothing_replaced():
    stats = DiagnosticGroup("renderer")
    callback = Freshness({"max_age_s": 0.5, "newest_first": True}, stats).only(lambda m: None)
    for _ in range(3):
        callback(None, {"publication_sequence_number": None, "source_timestamp": time.time_ns()})
    assert "skipped" not in stats.values
