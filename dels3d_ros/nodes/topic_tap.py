"""Serialized subscriptions to chosen topics, made once a topic has a publisher and made again when a publisher
appears that the subscription cannot match: how the recorder and the viewer take every publisher's messages and
pass them on without decoding them."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

from rclpy.node import Node
from rclpy.qos import QoSProfile

from .bag_replay import message_class
from .diagnostics import DiagnosticGroup
from .qos import accepts, matching_publishers

DISCOVERY_PERIOD_S = 0.2
SEEN_PER_TOPIC = 1000     # the messages remembered per topic, to pass on once what both subscriptions got


class TopicTap:
    """on_message(topic, msgtype, data, writer) for every message of the wanted topics, once each (writer: the
    publisher's GID, b"" where the middleware gives none); on_subscribed(topic,
    msgtype, qos) when a topic is first subscribed. A publisher the subscription does not match (a best-effort
    camera after the graph's reliable ones, a volatile one after latched ones) replaces it, counted in `stats` as
    `resubscribed`; the two overlap until the new one has matched, and a message both received goes on once."""

    def __init__(self, node: Node, wanted: list[str], depth: int, on_message: Callable[[str, str, bytes, bytes], None],
                 on_subscribed: Callable[[str, str, QoSProfile], None] | None = None,
                 stats: DiagnosticGroup | None = None) -> None:
        self.node, self.wanted, self.depth = node, list(wanted), depth
        self.on_message, self.on_subscribed, self.stats = on_message, on_subscribed, stats
        self.subs: dict[str, object] = {}
        # (a replaced subscription, its successor, whether the successor was seen matched at the last discovery)
        self._retiring: list[tuple[object, object, bool]] = []
        self._seen: dict[str, tuple[set, deque]] = {}
        self.discover()
        node.create_timer(DISCOVERY_PERIOD_S, self.discover)

    def discover(self) -> None:
        for topic, types in self.node.get_topic_names_and_types():
            if topic not in self.wanted or not types:
                continue
            # the graph's own subscriptions put a topic on the graph before any publisher: its QoS is not known
            pubs = self.node.get_publishers_info_by_topic(topic)
            old = self.subs.get(topic)
            if not pubs or (old is not None and all(accepts(old.qos_profile, p.qos_profile) for p in pubs)):
                continue
            self._subscribe(topic, types[0], matching_publishers(self.node, topic, self.depth), old)
        self._retire()

    def _subscribe(self, topic: str, msgtype: str, qos: QoSProfile, old) -> None:
        def received(data: bytes, info: dict) -> None:
            writer = self._first_time(topic, info)
            if writer is not None:
                self.on_message(topic, msgtype, data, writer)
        self.subs[topic] = self.node.create_subscription(message_class(msgtype), topic, received, qos, raw=True)
        if old is None:
            if self.on_subscribed is not None:
                self.on_subscribed(topic, msgtype, qos)
            return
        self._retiring.append((old, self.subs[topic], False))
        if self.stats is not None:
            self.stats.count("resubscribed")
        self.node.get_logger().info(
            f"{topic}: a publisher the subscription could not match appeared; subscribed again "
            f"({qos.reliability.name.lower()}, {qos.durability.name.lower()})")

    def _first_time(self, topic: str, info: dict) -> bytes | None:
        """The message's writer, or None for one the other subscription of a handover already passed on (same
        writer, same number)."""
        gid, number = info.get("publisher_gid"), info.get("publication_sequence_number")
        if gid is None or number is None:
            return b""
        writer = bytes(gid["data"])
        key = (writer, number)
        seen, order = self._seen.setdefault(topic, (set(), deque()))
        if key in seen:
            return None
        seen.add(key)
        order.append(key)
        if len(order) > SEEN_PER_TOPIC:
            seen.discard(order.popleft())
        return writer

    def _retire(self) -> None:
        """A replaced subscription goes one discovery period after its successor matched every publisher: what it
        had queued by then has been taken, and since then the successor gets everything."""
        keep = []
        for old, new, was_matched in self._retiring:
            if was_matched:
                self.node.destroy_subscription(old)
                continue
            matched = new.get_publisher_count() >= len(self.node.get_publishers_info_by_topic(new.topic_name))
            keep.append((old, new, matched))
        self._retiring = keep
