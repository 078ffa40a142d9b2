"""bag_replay: plays a drive bag (rosbag2 directory or bare .mcap) onto its topics, paced by its log
times, header stamps untouched (messages go out as the serialized bytes in the bag).

With `lockstep_topic` (the camera's) each of its messages after the first goes out only once the graph has
answered the one before on every `lockstep_answers` topic (a message with its header stamp), or after
`lockstep_timeout` (counted): a recorded drive then gives the same figures on a slow or busy machine as on a
calm one. The rest of the bag keeps its pace around those waits."""

from __future__ import annotations

import importlib
import sys
import time

import rclpy
from builtin_interfaces.msg import Time
from rclpy.duration import Duration
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Bool

from ..core.bags import BagError, BagSource
from ..core.stamps import serialized_header_stamp_ns
from .diagnostics import Diagnostics
from .qos import LATCHED
from .runner import GuardedNode, Param, StartupError, declare_params, run_node


def message_class(msgtype: str):
    """'sensor_msgs/msg/Image' -> the rclpy message class."""
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def frames_marked(messages, topic: str):
    """(message, whether the next frame of `topic` starts there) for a lockstep replay: at the first message logged
    at or after that frame's, so that its camera_info waits with it and what was logged before it (the last
    frame's GPS/IMU after its stamp, which the renderer waits for) goes first. One frame is read ahead; with no
    topic, nothing starts a frame."""
    if not topic:
        yield from ((m, False) for m in messages)
        return
    held = []
    for m in messages:
        held.append(m)
        if m.topic == topic:
            first = next(i for i, h in enumerate(held) if h.log_time_ns >= m.log_time_ns)
            yield from ((h, i == first) for i, h in enumerate(held))
            held = []
    yield from ((h, False) for h in held)


PARAMS = (
    Param("bag_path", "", "rosbag2 directory or .mcap file to play"),
    Param("rate", 1.0, "playback speed factor; 0 plays as fast as possible", (0.0, 1000.0)),
    Param("loop", False, "start again at the end"),
    Param("start_offset", 0.0, "seconds into the bag to start at", (0.0, 1e9)),
    Param("duration", 0.0, "seconds to play; 0 plays to the end", (0.0, 1e9)),
    Param("topics", [""], "topics to play; empty plays all"),
    Param("remap", [""], "list of 'from:=to' topic renames"),
    Param("wait_for_subscribers", 0, "wait until every topic has this many subscribers", (0, 1000)),
    Param("topic_subscribers", [""], "list of 'topic:=n': wait until that topic has n subscribers matched (a "
          "graph's known readers: a drive started before one matched loses that reader its first frames)"),
    Param("topic_readers", [""], "list of 'topic:=node,node': wait until each named node subscribes to that topic "
          "and is matched (a count alone is met by a viewer beside the graph)"),
    Param("wait_timeout", 30.0, "seconds to wait for the subscribers", (0.0, 3600.0)),
    Param("wait_for_ready", "", "latched std_msgs/Bool topic that must read true before the first message (e.g. "
          "/dels3d/render/ready); empty: no wait"),
    Param("ready_timeout", 60.0, "seconds to wait for wait_for_ready", (0.0, 3600.0)),
    Param("initial_pose_from", "", "a PoseWithCovarianceStamped topic of the bag whose first message in the window "
          "goes out on /initialpose (every second) while waiting for wait_for_ready, so the stack loads the map "
          "there"),
    Param("queue_depth", 100, "publisher history depth", (1, 10000)),
    Param("progress_period", 5.0, "seconds between progress lines; 0: none", (0.0, 3600.0)),
    Param("publish_clock", False, "publish /clock from the bag's log times"),
    Param("lockstep_topic", "", "a topic of the bag (the camera's) whose next message goes out only once every "
          "lockstep_answers topic has answered the last one (same header stamp); empty: play at the bag's pace"),
    Param("lockstep_answers", [""], "the graph's topics that answer each lockstep_topic message (with its stamp)"),
    Param("lockstep_timeout", 10.0, "seconds to wait for the answers before sending the next frame anyway "
          "(counted as a timeout)", (0.0, 3600.0)),
)


class BagReplay(GuardedNode):
    def __init__(self) -> None:
        super().__init__("bag_replay")

        p = declare_params(self, PARAMS)
        path, topics, depth = p["bag_path"], [t for t in p["topics"] if t], int(p["queue_depth"])
        self.rate, self.loop = float(p["rate"]), bool(p["loop"])
        self.start_offset, self.duration = float(p["start_offset"]), float(p["duration"])
        remap = dict(r.split(":=", 1) for r in p["remap"] if r)
        self.wait_subs = int(p["wait_for_subscribers"])
        self.topic_subs = {t: int(n) for t, n in (r.split(":=", 1) for r in p["topic_subscribers"] if r)}
        self.topic_readers = {t: [n for n in names.split(",") if n]
                              for t, names in (r.split(":=", 1) for r in p["topic_readers"] if r)}
        self.wait_timeout, self.ready_timeout = float(p["wait_timeout"]), float(p["ready_timeout"])
        self.ready_topic, self.initial_pose_from = p["wait_for_ready"], p["initial_pose_from"]
        self.progress_period = float(p["progress_period"])
        publish_clock = bool(p["publish_clock"])
        self.lockstep_topic, self.lockstep_timeout = p["lockstep_topic"], float(p["lockstep_timeout"])
        self.lockstep_answers = [t for t in p["lockstep_answers"] if t]
        if self.lockstep_topic and not self.lockstep_answers:
            raise StartupError("bag_replay: parameter lockstep_topic needs lockstep_answers (the topics that answer)")
        try:
            self.source = BagSource(path)
            self.topics = topics or sorted(self.source.topics)
            self.source.check_topics(self.topics)
            if self.lockstep_topic and self.lockstep_topic not in self.topics:
                raise BagError(f"lockstep_topic {self.lockstep_topic!r} is not among the topics played "
                               f"({self.topics})")
        except BagError as e:
            raise StartupError(f"bag_replay: parameter bag_path={path!r}: {e}") from None
        if self.source.warning:
            self.get_logger().warning(self.source.warning)
        pose_type = "geometry_msgs/msg/PoseWithCovarianceStamped"
        if self.initial_pose_from and self.source.topics.get(self.initial_pose_from) != pose_type:
            raise StartupError(f"bag_replay: parameter initial_pose_from={self.initial_pose_from!r}: the bag has no "
                               f"{pose_type} topic of that name ({sorted(self.source.topics)})")
        qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        # /tf_static is latched, as tf2's static broadcaster publishes it: a node that starts later still gets it
        self.pubs = {t: self.create_publisher(message_class(self.source.topics[t]), remap.get(t, t),
                                              LATCHED if t == "/tf_static" else qos)
                     for t in self.topics}
        self.clock_pub = self.create_publisher(Clock, "/clock", 10) if publish_clock else None
        self.diag = Diagnostics(self)       # published from the play loop: run() does not spin
        self.stats = self.diag.group("replay")

    def _short_of_subscribers(self, of_graph: bool) -> dict[str, str]:
        """Topics with fewer matched subscribers than wait_for_subscribers (or, of_graph, than the graph shows):
        'matched of wanted'."""
        short = {}
        for t, p in self.pubs.items():
            wanted = max(self.wait_subs, self.topic_subs.get(t, 0),
                         self.count_subscribers(p.topic_name) if of_graph else 0)
            if p.get_subscription_count() < wanted:
                short[t] = f"{p.get_subscription_count()} of {wanted}"
            present = {i.node_name for i in self.get_subscriptions_info_by_topic(p.topic_name)}
            if missing := [n for n in self.topic_readers.get(t, []) if n not in present]:
                short[t] = f"no subscription yet from {', '.join(missing)}"
        return short

    def _wait_for_subscribers(self) -> bool:
        """Until every topic has wait_for_subscribers matched and every subscription the graph shows is matched:
        a count of one must not start the drive while a second node's (the segmenter's images) is known but not
        matched yet, or that node loses the first frames. False if fewer than wait_for_subscribers matched in
        time; a known subscription that never matches (its QoS does not fit) is only warned about."""
        deadline = time.monotonic() + self.wait_timeout
        while time.monotonic() < deadline:
            if not self._short_of_subscribers(of_graph=True):
                return True
            time.sleep(0.05)
        short = self._short_of_subscribers(of_graph=False)
        if short:
            self.get_logger().error(f"gave up after {self.wait_timeout} s waiting for subscribers: {short}")
            return False
        self.get_logger().warning(f"subscriptions on the graph not matched after {self.wait_timeout} s (QoS?): "
                                  f"{self._short_of_subscribers(of_graph=True)}; playing")
        return True

    def _wait_for_ready(self, start_ns: int) -> bool:
        """Spin until the latched ready topic says true, repeating the initial pose each second; False on timeout."""
        got = []
        self.create_subscription(Bool, self.ready_topic, lambda m: got.append(m.data), LATCHED)
        initial, pub = None, None
        if self.initial_pose_from:
            initial = next(self.source.messages([self.initial_pose_from], start_ns, None), None)
            pub = self.create_publisher(message_class(self.source.topics[self.initial_pose_from]), "/initialpose", 10)
        deadline = time.monotonic() + self.ready_timeout
        next_pose = time.monotonic()
        while time.monotonic() < deadline:
            if got and got[-1]:
                self.get_logger().info(f"{self.ready_topic} is true: starting")
                return True
            if initial is not None and time.monotonic() >= next_pose:
                pub.publish(initial.data)
                next_pose += 1.0
            rclpy.spin_once(self, timeout_sec=0.05)
        why = f"gave up after {self.ready_timeout} s waiting for {self.ready_topic} to be true"
        self.get_logger().error(why + (" (no message on it)" if not got else ""))
        self.stats.error(why)
        self.diag.publish()
        return False

    def _report(self, played: int, log_time_ns: int, t0_wall: float) -> None:
        span = (self.source.end_ns - self.source.start_ns) / 1e9
        self.get_logger().info(f"{(log_time_ns - self.source.start_ns) / 1e9:.1f} of {span:.1f} s of the bag played "
                               f"({played} messages in {time.monotonic() - t0_wall:.1f} s)")

    def run(self) -> int:
        """Play (and loop); exit code 0, or 1 on a bad record or missing subscribers."""
        if (self.wait_subs or self.topic_subs or self.topic_readers) and not self._wait_for_subscribers():
            return 1
        start = self.source.start_ns + int(self.start_offset * 1e9)
        if self.ready_topic and not self._wait_for_ready(start):
            return 1
        waits = self.wait_subs or self.topic_subs
        if waits and self.ready_topic and not self._wait_for_subscribers():     # those discovered meanwhile
            return 1
        if self.lockstep_topic and not self._subscribe_answers():
            return 1
        stop = start + int(self.duration * 1e9) if self.duration > 0 else None
        while True:
            ok = self._play(start, stop)
            self._flush()
            if not ok:
                return 1
            if not self.loop:
                return 0

    def _play(self, start: int, stop: int | None) -> bool:
        played, t0_wall, t0_bag = 0, time.monotonic(), None
        started = t0_wall          # t0_wall moves on by each lockstep wait; this does not
        next_report = t0_wall + self.progress_period
        next_diag = t0_wall
        pending = None             # the stamp of the last lockstep frame sent
        try:
            for msg, frame_starts in frames_marked(self.source.messages(self.topics, start, stop),
                                                   self.lockstep_topic):
                t0_bag = msg.log_time_ns if t0_bag is None else t0_bag
                if frame_starts and pending is not None:
                    t0_wall += self._await_answers(pending)     # the bag's pace resumes after the wait
                if msg.topic == self.lockstep_topic:
                    pending = serialized_header_stamp_ns(msg.data)
                if self.rate > 0:
                    delay = t0_wall + (msg.log_time_ns - t0_bag) / 1e9 / self.rate - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                if self.clock_pub is not None:
                    sec, ns = divmod(msg.log_time_ns, 10**9)
                    self.clock_pub.publish(Clock(clock=Time(sec=sec, nanosec=ns)))
                self.pubs[msg.topic].publish(msg.data)
                now = time.monotonic()
                played += 1
                self.stats.count("played")
                self.stats.values["bag_time_s"] = round((msg.log_time_ns - self.source.start_ns) / 1e9, 3)
                # the pacing as published (a listener's receive times also measure its own load)
                self.stats.values["pass_wall_s"] = round(now - started, 3)     # the first goes out at started
                if now >= next_diag:
                    next_diag = now + 1.0
                    self.diag.publish()
                if self.progress_period > 0 and now >= next_report:
                    next_report += self.progress_period
                    self._report(played, msg.log_time_ns, started)
        except (BagError, ValueError) as e:
            self.get_logger().error(f"replay stopped: {e}; {played} messages played")
            self.stats.error(str(e))
            self.diag.publish()
            return False
        if pending is not None:
            self._await_answers(pending)
            c = self.stats.values
            self.get_logger().info(f"lockstep on {self.lockstep_topic}: {c.get('lockstep_answered', 0)} frames "
                                   f"answered, {c.get('lockstep_timeouts', 0)} timed out after "
                                   f"{self.lockstep_timeout:g} s")
        self.diag.publish()
        self.get_logger().info(f"played {played} messages of {len(self.topics)} topics "
                               f"in {time.monotonic() - started:.1f} s")
        return True

    def _subscribe_answers(self) -> bool:
        """Subscriptions to the answer topics, of the types and reliability their publishers have; False (logged)
        if one has no publisher within wait_timeout."""
        self.answered: dict[str, set[int]] = {t: set() for t in self.lockstep_answers}
        deadline = time.monotonic() + self.wait_timeout
        for topic in self.lockstep_answers:
            while not (infos := self.get_publishers_info_by_topic(topic)):
                if time.monotonic() > deadline:
                    self.get_logger().error(f"lockstep: nothing publishes {topic} after {self.wait_timeout} s")
                    return False
                time.sleep(0.05)
            qos = QoSProfile(depth=100, reliability=infos[0].qos_profile.reliability)
            self.create_subscription(message_class(infos[0].topic_type), topic,
                                     lambda data, t=topic: self._on_answer(t, data), qos, raw=True)
        return True

    def _on_answer(self, topic: str, data: bytes) -> None:
        try:
            self.answered[topic].add(serialized_header_stamp_ns(data))
        except ValueError as e:
            self.stats.drop(self.get_logger(), f"lockstep answer on {topic} dropped: {e}")

    def _await_answers(self, stamp: int) -> float:
        """Spin until every answer topic has a message stamped `stamp`, or lockstep_timeout; the seconds waited."""
        t0 = time.monotonic()
        while any(stamp not in got for got in self.answered.values()):
            if time.monotonic() - t0 > self.lockstep_timeout:
                missing = [t for t, got in self.answered.items() if stamp not in got]
                why = (f"lockstep: no answer on {', '.join(missing)} for the frame stamped {stamp} after "
                       f"{self.lockstep_timeout:g} s: sending the next")
                self.stats.count("lockstep_timeouts")
                self.stats.error(why)
                self.get_logger().warning(why, throttle_duration_sec=5.0)
                break
            rclpy.spin_once(self, timeout_sec=0.01)
        else:
            self.stats.count("lockstep_answered")
        for got in self.answered.values():        # what is answered is not awaited again
            got.difference_update([s for s in got if s <= stamp])
        return time.monotonic() - t0

    def _flush(self) -> None:
        """Wait until reliable subscribers have every message: an exiting publisher drops what is in flight."""
        for topic, pub in [*self.pubs.items(), ("/diagnostics", self.diag.publisher)]:
            if not pub.wait_for_all_acked(Duration(seconds=self.wait_timeout)):
                self.get_logger().warning(f"{topic}: not every subscriber acknowledged the last messages")


NODE = BagReplay   # for `dels3d stack --single-process`


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(BagReplay, args))


if __name__ == "__main__":
    main()
