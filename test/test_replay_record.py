"""bag_replay and recorder as real processes over DDS: a drive bag goes through and comes back."""

import collections
import signal
import subprocess
import sys
import time

import pytest
from mcap_ros2.reader import read_ros2_messages
from node_process import NodeProcess, wait_until

from dels3d_ros.core.bags import BagError, BagSource
from dels3d_ros.launch.processes import stop
from dels3d_ros.nodes.bag_replay import frames_marked

pytestmark = pytest.mark.graph

TOPICS = ["/camera/image_raw", "/gnss_imu/pose", "/ground_truth/pose"]


def test_replayed_drive_is_recorded_completely_and_reads_back_in_both_readers(drive_bag, tmp_path):
    rec = NodeProcess("recorder", {"output": str(tmp_path / "rec"), "topics": str(TOPICS).replace("'", '"')})
    try:
        play = NodeProcess("bag_replay", {"bag_path": str(drive_bag), "topics": str(TOPICS).replace("'", '"'),
                                          "rate": 4.0, "wait_for_subscribers": 1, "wait_timeout": 30.0})
        assert play.p.wait(120) == 0, play.output
    finally:
        rec.p.send_signal(signal.SIGTERM)
        rec.p.wait(30)
    assert rec.p.returncode == 0, rec.output
    source = list(BagSource(drive_bag).messages(TOPICS))
    recorded = list(BagSource(tmp_path / "rec").messages(TOPICS))
    for topic in TOPICS:
        want = [m.data for m in source if m.topic == topic]
        got = [m.data for m in recorded if m.topic == topic]
        assert got == want, topic            # every message, byte for byte, in order (stamps included)
    mcap = list(read_ros2_messages(str(next((tmp_path / "rec").glob("*.mcap")))))
    assert len(mcap) == len(source)
    first_image = next(m.ros_msg for m in mcap if m.channel.topic == "/camera/image_raw")
    assert (first_image.width, first_image.height, first_image.encoding) == (608, 512, "rgb8")


def test_replay_of_a_missing_topic_lists_what_the_bag_has(drive_bag):
    play = NodeProcess("bag_replay", {"bag_path": str(drive_bag), "topics": '["/nope"]'})
    assert play.p.wait(60) == 2
    assert "/nope" in play.output and "/camera/image_raw (sensor_msgs/msg/Image)" in play.output


def test_truncated_mcap_plays_up_to_the_damage_then_stops_saying_how_much_was_played(drive_bag, tmp_path):
    mcap = next(drive_bag.glob("*.mcap"))
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    source = BagSource(cut)
    assert not source.indexed and "before the damage" in source.warning
    readable = []
    with pytest.raises(BagError, match=r"cut.mcap: bad record after \d+ good messages") as err:
        for m in source.messages():
            readable.append(m)
    assert f"after {len(readable)} good" in str(err.value)
    whole = list(BagSource(mcap).messages())
    assert 0 < len(readable) < len(whole)
    assert {m.data for m in readable} <= {m.data for m in whole}   # what was read before the cut is intact

    rec = NodeProcess("recorder", {"output": str(tmp_path / "rec"), "topics": str(TOPICS).replace("'", '"')})
    try:
        play = NodeProcess("bag_replay", {"bag_path": str(cut), "topics": str(TOPICS).replace("'", '"'),
                                          "rate": 0.0, "wait_for_subscribers": 1})
        assert play.p.wait(60) == 1
    finally:
        rec.p.send_signal(signal.SIGTERM)
        rec.p.wait(30)
    assert "cut.mcap" in play.output and "Traceback" not in play.output
    played = [m for m in readable if m.topic in TOPICS]
    assert f"{len(played)} messages played" in play.output
    assert sorted(m.data for m in BagSource(tmp_path / "rec").messages()) == sorted(m.data for m in played)


def test_an_mcap_with_nothing_readable_is_refused_naming_the_file(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + bytes(100))
    with pytest.raises(BagError, match="junk.mcap"):
        BagSource(junk)
    play = NodeProcess("bag_replay", {"bag_path": str(junk)})
    assert play.p.wait(60) == 2 and "junk.mcap" in play.output and "Traceback" not in play.output


def test_dels3d_record_keeps_everything_it_received_when_interrupted(drive_bag, tmp_path):
    from dels3d_ros.launch.processes import ros_env

    rec = subprocess.Popen([sys.executable, "-m", "dels3d_ros.cli", "record", "/gnss_imu/pose", "--out",
                            str(tmp_path / "r")], env=ros_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                           text=True)
    try:
        play = NodeProcess("bag_replay", {"bag_path": str(drive_bag), "topics": '["/gnss_imu/pose"]', "rate": 0.0,
                                          "wait_for_subscribers": 1})
        assert play.p.wait(60) == 0, play.output
    finally:
        rec.send_signal(signal.SIGINT)
        out = rec.communicate(timeout=30)[0]
    assert rec.returncode == 0, out
    want = [m.data for m in BagSource(drive_bag).messages(["/gnss_imu/pose"])]
    assert [m.data for m in BagSource(tmp_path / "r").messages()] == want


def recorder_wrote(listen: "Listener", topic: str) -> int:
    """How many messages of topic the recorder says (in its latest /diagnostics) it has written."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message

    for data in reversed(listen.data("/diagnostics")):
        for s in deserialize_message(data, DiagnosticArray).status:
            if s.name == "recorder: recording":
                return int({kv.key: kv.value for kv in s.values}.get(topic, 0))
    return 0


class Listener:
    """This process's subscriptions (serialized) to what a replay publishes, spun on a thread."""

    def __init__(self, topics: dict):
        import threading

        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        rclpy.init()
        self.node = rclpy.create_node("replay_listener")
        self.got = {t: [] for t in topics}
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        for topic, msg_type in topics.items():
            self.node.create_subscription(msg_type, topic, lambda d, t=topic: self.got[t].append((time.monotonic(), d)),
                                          qos, raw=True)
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        threading.Thread(target=self.ex.spin, daemon=True).start()

    def data(self, topic):
        return [d for _, d in self.got[topic]]

    def close(self):
        import rclpy

        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.shutdown()


def test_replay_plays_a_window_of_one_topic_remapped_with_clock_from_the_log_times(drive_bag):
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rosbags.typesys import Stores, get_typestore
    from rosgraph_msgs.msg import Clock

    source = BagSource(drive_bag)
    t0 = source.start_ns + 5 * 10**9
    window = [m for m in source.messages(["/gnss_imu/pose"]) if t0 <= m.log_time_ns < t0 + 10 * 10**9]
    from diagnostic_msgs.msg import DiagnosticArray

    listen = Listener({"/replayed/pose": PoseWithCovarianceStamped, "/clock": Clock, "/diagnostics": DiagnosticArray})
    try:
        play = NodeProcess("bag_replay", {"bag_path": str(drive_bag), "topics": '["/gnss_imu/pose"]',
                                          "remap": '["/gnss_imu/pose:=/replayed/pose"]', "start_offset": 5.0,
                                          "duration": 10.0, "rate": 4.0, "publish_clock": True,
                                          "wait_for_subscribers": 1})
        assert play.p.wait(60) == 0, play.output
        # acknowledged before the replay exited; the listener's thread may still be handing them over
        assert wait_until(lambda: len(listen.got["/replayed/pose"]) >= len(window), 10)
        assert listen.data("/replayed/pose") == [m.data for m in window]        # that window, that topic, as is
        span = (window[-1].log_time_ns - window[0].log_time_ns) / 1e9
        ts = get_typestore(Stores.ROS2_KILTED)
        clock = [ts.deserialize_cdr(d, "rosgraph_msgs/msg/Clock").clock for d in listen.data("/clock")]
        clock_ns = [c.sec * 10**9 + c.nanosec for c in clock]
        assert clock_ns and clock_ns == sorted(clock_ns)
        assert set(clock_ns) <= {m.log_time_ns for m in window} and clock_ns[-1] == window[-1].log_time_ns
        last = ts.deserialize_cdr(listen.data("/diagnostics")[-1], "diagnostic_msgs/msg/DiagnosticArray").status[0]
        assert last.name == "bag_replay: replay"
        values = {kv.key: kv.value for kv in last.values}
        assert values["played"] == str(len(window))
        # paced at 4x, as the replay published them: never early, and late by no more than scheduling
        assert span / 4.0 - 0.01 <= float(values["pass_wall_s"]) <= span / 4.0 + 1.0, values
    finally:
        listen.close()


def test_a_looping_replay_starts_again_at_the_beginning(drive_bag):
    from geometry_msgs.msg import PoseWithCovarianceStamped

    source = BagSource(drive_bag)
    window = [m.data for m in source.messages(["/gnss_imu/pose"]) if m.log_time_ns < source.start_ns + 3 * 10**9]
    listen = Listener({"/gnss_imu/pose": PoseWithCovarianceStamped})
    play = NodeProcess("bag_replay", {"bag_path": str(drive_bag), "topics": '["/gnss_imu/pose"]', "loop": True,
                                      "duration": 3.0, "rate": 0.0, "wait_for_subscribers": 1})
    try:
        deadline = time.monotonic() + 60
        while len(listen.got["/gnss_imu/pose"]) < 3 * len(window) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert play.p.poll() is None, play.output                                # still playing
        assert listen.data("/gnss_imu/pose")[: 3 * len(window)] == window * 3
    finally:
        stop(play.p)
        listen.close()


def test_the_recorder_gets_a_latched_message_published_before_it_started(tiny_dataset, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray

    server = NodeProcess("map_server", {"map_path": str(tiny_dataset / "map")})
    listen = Listener({"/diagnostics": DiagnosticArray})
    try:
        assert server.wait_for("serving"), server.output
        rec = NodeProcess("recorder", {"output": str(tmp_path / "rec"), "topics": '["/dels3d/map/info"]'})
        assert rec.wait_for("recording /dels3d/map/info"), rec.output
        assert "transient_local" in rec.output
        assert wait_until(lambda: recorder_wrote(listen, "/dels3d/map/info") == 1, 30), rec.output
        rec.p.send_signal(signal.SIGTERM)
        assert rec.p.wait(30) == 0, rec.output
    finally:
        stop(server.p)
        listen.close()
    recorded = list(BagSource(tmp_path / "rec").messages())
    assert len(recorded) == 1 and recorded[0].msgtype == "dels3d_msgs/msg/MapInfo"


def test_lockstep_sends_each_frame_once_the_graph_answered_the_one_before_and_counts_what_never_was(drive_bag):
    frames = sum(1 for m in BagSource(drive_bag).messages(["/camera/image_raw"]))
    # a real node answers each image with its stamp (image_relay); the replay is told to go as fast as it can
    relay = NodeProcess("image_relay", {"input": "/camera/image_raw", "output": "/answer"})
    try:
        play = NodeProcess("bag_replay", {"bag_path": str(drive_bag), "topics": '["/camera/image_raw"]', "rate": 0.0,
                                          "wait_for_subscribers": 1, "lockstep_topic": "/camera/image_raw",
                                          "lockstep_answers": '["/answer"]'})
        assert play.p.wait(120) == 0, play.output
        assert f"{frames} frames answered, 0 timed out" in play.output, play.output
        # a topic that never carries a frame's stamp (bag_replay's own /diagnostics): each frame waits its timeout,
        # is counted, and the drive still ends
        never = NodeProcess("bag_replay", {"bag_path": str(drive_bag), "topics": '["/camera/image_raw"]',
                                           "rate": 0.0, "wait_for_subscribers": 1, "duration": 2.0,
                                           "lockstep_topic": "/camera/image_raw", "lockstep_timeout": 0.3,
                                           "lockstep_answers": '["/answer", "/diagnostics"]'})
        assert never.p.wait(60) == 0, never.output
        shown = next(line for line in never.output.splitlines() if "frames answered" in line)
        assert "0 frames answered" in shown and " 0 timed out" not in shown, never.output
        assert "no answer on /diagnostics" in never.output
    finally:
        stop(relay.p)


def test_a_lockstep_frame_starts_at_its_first_message_so_the_last_frames_later_poses_go_before_the_wait():
    m = collections.namedtuple("m", "topic log_time_ns")
    # as a car records it: camera_info and image at 100 and 200, GPS/IMU on its own clock between and after
    bag = [m("/info", 100), m("/image", 100), m("/gnss", 110), m("/gnss", 190), m("/info", 200), m("/image", 200),
           m("/gnss", 200), m("/gnss", 210)]
    marks = [(msg.topic, msg.log_time_ns) for msg, starts in frames_marked(bag, "/image") if starts]
    assert marks == [("/info", 100), ("/info", 200)]
    assert [msg for msg, _ in frames_marked(bag, "/image")] == bag          # every message, in order
    assert not any(starts for _, starts in frames_marked(bag, ""))
