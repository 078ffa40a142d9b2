"""/diagnostics for every node: named groups of counters, after Autoware's status groups."""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node


@dataclass
class DiagnosticGroup:
    """One concern of a node (e.g. "tile_service"): counters, recent latencies, the last error."""

    name: str
    values: dict[str, object] = field(default_factory=dict)
    errors: int = 0
    last_error: str = ""
    latencies_ms: deque = field(default_factory=lambda: deque(maxlen=200))
    done_at: deque = field(default_factory=lambda: deque(maxlen=200))     # monotonic times of the same events
    _errors_reported: int = 0
    condition: tuple[bytes, str] | None = None     # a standing state (level, message), e.g. a stale input

    def set_condition(self, level: bytes, message: str) -> None:
        """WARN or ERROR until clear_condition(): a state, unlike error(), which is one event."""
        self.condition = (level, message)

    def clear_condition(self) -> None:
        self.condition = None

    def count(self, key: str, n: int = 1) -> None:
        self.values[key] = int(self.values.get(key, 0)) + n

    def processed(self, latency_ms: float) -> None:
        """One message handled, taking latency_ms: feeds the latency median and the rate."""
        self.latencies_ms.append(latency_ms)
        self.done_at.append(time.monotonic())

    def error(self, message: str) -> None:
        self.errors += 1
        self.last_error = message

    def drop(self, logger, message: str) -> None:
        """A bad input refused: counted as dropped, kept as the last error, logged at most every 5 s."""
        self.count("dropped")
        self.error(message)
        logger.warning(message, throttle_duration_sec=5.0)

    def status(self, node_name: str) -> DiagnosticStatus:
        fresh = self.errors > self._errors_reported
        self._errors_reported = self.errors
        kv = dict(self.values, errors=self.errors, last_error=self.last_error)
        if self.latencies_ms:
            kv["latency_median_ms"] = round(float(np.median(self.latencies_ms)), 3)
        if len(self.done_at) > 1 and time.monotonic() - self.done_at[-1] < 5.0:     # a stalled input reads 0
            kv["rate_hz"] = round((len(self.done_at) - 1) / max(self.done_at[-1] - self.done_at[0], 1e-9), 2)
        elif self.done_at:
            kv["rate_hz"] = 0.0
        level, message = (DiagnosticStatus.WARN, self.last_error) if fresh else (DiagnosticStatus.OK, "ok")
        if self.condition is not None and ord(self.condition[0]) >= ord(level):
            level, message = self.condition
        return DiagnosticStatus(
            level=level, name=f"{node_name}: {self.name}", hardware_id=node_name, message=message,
            values=[KeyValue(key=k, value=str(v)) for k, v in kv.items()])


class Diagnostics:
    """Publishes the node's groups on /diagnostics at a fixed period."""

    def __init__(self, node: Node, period_s: float = 1.0) -> None:
        self._node = node
        self._groups: dict[str, DiagnosticGroup] = {}
        self.publisher = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
        node.create_timer(period_s, self.publish)

    def group(self, name: str) -> DiagnosticGroup:
        return self._groups.setdefault(name, DiagnosticGroup(name))

    def publish(self) -> None:
        msg = DiagnosticArray()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        msg.status = [g.status(self._node.get_name()) for g in self._groups.values()]
        self.publisher.publish(msg)
