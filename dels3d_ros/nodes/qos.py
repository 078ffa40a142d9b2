"""QoS profiles shared by the nodes."""

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from .runner import Param

# The pose and odometry streams' queues, both ends: no message may be lost while another callback runs (a 13 MB
# tile answer arriving); frame inputs have their own depth, nodes/freshness.py
DEEP = 100
# Latched data (the map): late subscribers still get the last message.
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def matching_publishers(node: Node, topic: str, depth: int) -> QoSProfile:
    """Like ros2 bag: reliable unless a publisher is best effort (it would not match), and transient local
    when every publisher is (so a latched message published before the subscription still arrives)."""
    pubs = node.get_publishers_info_by_topic(topic)
    best_effort = any(p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for p in pubs)
    latched = bool(pubs) and all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pubs)
    return QoSProfile(depth=depth,
                      reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def accepts(subscription: QoSProfile, publisher: QoSProfile) -> bool:
    """Whether DDS matches them: a reliable reader needs a reliable writer, a transient-local one a latched one."""
    return ((subscription.reliability != ReliabilityPolicy.RELIABLE
             or publisher.reliability == ReliabilityPolicy.RELIABLE)
            and (subscription.durability != DurabilityPolicy.TRANSIENT_LOCAL
                 or publisher.durability == DurabilityPolicy.TRANSIENT_LOCAL))


# The camera topics' subscriptions (pose_cnn, segmenter: images; renderer: camera_info). Best effort accepts
# camera drivers (best effort) and reliable publishers alike, but a best-effort reader loses what a publisher
# sends before the reader's side has matched it: a replay's first frame under load. Fed by a reliable
# publisher (our replay, a drive player), reliable loses nothing; it does not match a best-effort driver.
CAMERA_RELIABILITY = Param("camera_reliability", "best_effort",
                           "QoS of the camera subscriptions: best_effort (camera drivers, and any publisher) or "
                           "reliable (a reliable publisher such as bag_replay: nothing lost at the start)")


def camera_qos(reliability: str, depth: int = DEEP) -> QoSProfile:
    """The camera subscriptions' QoS for a camera_reliability value; ValueError names a bad one."""
    policies = {"best_effort": ReliabilityPolicy.BEST_EFFORT, "reliable": ReliabilityPolicy.RELIABLE}
    if reliability not in policies:
        raise ValueError(f"parameter camera_reliability={reliability!r}: expected best_effort or reliable")
    return QoSProfile(depth=depth, reliability=policies[reliability])
