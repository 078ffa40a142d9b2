"""Serialized subscriptions to chosen topics, made as each topic's type appears on the graph: how the
recorder and the viewer take messages they pass on without decoding them."""

from __future__ import annotations

from collections.abc import Callable

from rclpy.node import Node

from .bag_replay import message_class
from .qos import matching_publishers

DISCOVERY_PERIOD_S = 0.2


class TopicTap:
    """on_message(topic, msgtype, data) for every message of the wanted topics; on_subscribed(topic, msgtype,
    qos) once per topic."""

    def __init__(self, node: Node, wanted: list[str], depth: int, on_message: Callable[[str, str, bytes], None],
                 on_subscribed: Callable | None = None) -> None:
        self.node, self.wanted, self.depth = node, list(wanted), depth
        self.on_message, self.on_subscribed = on_message, on_subscribed
        self.subs: dict[str, object] = {}
        self.discover()
        node.create_timer(DISCOVERY_PERIOD_S, self.discover)

    def discover(self) -> None:
        for topic, types in self.node.get_topic_names_and_types():
            if topic in self.wanted and topic not in self.subs and types:
                msgtype = types[0]
                qos = matching_publishers(self.node, topic, self.depth)
                self.subs[topic] = self.node.create_subscription(
                    message_class(msgtype), topic, lambda data, t=topic, m=msgtype: self.on_message(t, m, data),
                    qos, raw=True)
                if self.on_subscribed is not None:
                    self.on_subscribed(topic, msgtype, qos)
