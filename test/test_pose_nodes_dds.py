"""map_server, renderer, pose_cnn, pose_gru and segmenter as real processes over real DDS, with the weights
the package ships; this process plays a noisy drive of a town the weights never saw (SynthTown tiny)."""

import cv2
import numpy as np
import pytest
import rclpy
from dels3d_msgs.msg import LabelMap
from geometry_msgs.msg import PoseWithCovarianceStamped, TwistWithCovarianceStamped
from nav_msgs.msg import Path
from node_process import EVERY_FRAME, NodeProcess, PosePlayer, spin_until, spin_while_coming
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import Image
from std_msgs.msg import Bool

from dels3d_ros.core.datasets.format import Dataset
from dels3d_ros.core.geometry import Pose, rotation_error, translation_error
from dels3d_ros.core.localization.odometry import OdometryNoise
from dels3d_ros.core.noise import GpsImuNoise
from dels3d_ros.launch.processes import stop
from dels3d_ros.nodes import conversions as conv
from dels3d_ros.nodes.qos import LATCHED

pytestmark = pytest.mark.graph

SEG_TIMEOUT_S = 10.0    # long: on a loaded machine the refined label map can take seconds


def diagnostics(node, group: str, node_name: str | None = None) -> dict:
    """The latest /diagnostics values of a node's group (node_name: group; the node named as the group)."""
    values = [{kv.key: kv.value for kv in s.values} for arr in node.diag for s in arr.status
              if s.name == f"{node_name or group}: {group}"]
    return values[-1] if values else {}


class Drive(PosePlayer):
    """Plays images beside camera_info and GPS/IMU poses; collects the two pose outputs by stamp."""

    def __init__(self):
        super().__init__()
        self.image_pub = self.create_publisher(Image, "/camera/image_raw", 100)
        self.cnn: dict[int, PoseWithCovarianceStamped] = {}
        self.refined: dict[int, PoseWithCovarianceStamped] = {}
        self.seg: dict[int, Image] = {}
        self.create_subscription(Image, "/dels3d/segmentation", lambda m: self.keep(self.seg, m), 50)
        self.ready = False
        self.create_subscription(PoseWithCovarianceStamped, "/dels3d/pose/cnn", lambda m: self.keep(self.cnn, m), 50)
        self.create_subscription(PoseWithCovarianceStamped, "/dels3d/pose/refined",
                                 lambda m: self.keep(self.refined, m), 50)
        # the renderer draws this once it has taken the refined pose in: its GNSS gate tracks from it
        self.refined_render: dict[int, LabelMap] = {}
        self.create_subscription(LabelMap, "/dels3d/render/refined", lambda m: self.keep(self.refined_render, m), 50)
        self.create_subscription(Bool, "/dels3d/render/ready", lambda m: setattr(self, "ready", m.data), LATCHED)
        self.twist_pub = self.create_publisher(TwistWithCovarianceStamped, "/vehicle/twist", 10)
        self.path: Path | None = None
        self.create_subscription(Path, "/dels3d/path/refined", lambda m: setattr(self, "path", m), LATCHED)

    def bring_up(self, ex, ds, name, pose, first_ns, procs, answered, warm_s: float, wait_s: float) -> None:
        """Camera_info and tiles around the start (GPS/IMU poses again until the renderer says ready: a pose sent
        before its subscription matched is lost), then warm-up frames before the drive, each under a stamp of its
        own (the pose CNN answers a stamp once), until one is answered(stamp) (every DDS link has matched)."""
        sent: list[int] = []

        def ready():
            sent.append(first_ns - 10 * 10**9 + len(sent) * 10**6)     # camera time goes forward from here
            self.send(ds, pose, sent[-1])
            return spin_until(ex, lambda: self.ready, 2.0)
        assert spin_until(ex, ready, 60), procs[1].output
        warmups: list[int] = []

        def warmed_up():
            warmups.append(first_ns - 5 * 10**9 + len(warmups) * 10**8)
            self.frame(ds, name, 0, pose, warmups[-1])
            return spin_until(ex, lambda: any(answered(w) for w in warmups), wait_s)
        assert spin_until(ex, warmed_up, warm_s), [p.output[-1500:] for p in procs[2:]]

    @staticmethod
    def keep(store, msg):
        store[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = msg

    def frame(self, ds, round_name, k, pose, stamp_ns, twist=None):
        """Image, camera_info, the GPS/IMU pose unless None, and the odometry (linear, angular) when given."""
        sec, ns = divmod(stamp_ns, 10**9)
        hdr = conv.header(conv.Time(sec=sec, nanosec=ns), "camera_optical")
        self.image_pub.publish(conv.image_to_msg(ds.image(round_name, ds.rounds[round_name].frames[k]), "rgb8", hdr))
        if twist is not None:
            self.twist_pub.publish(twist_msg(hdr, *twist))
        self.send(ds, pose, stamp_ns)


def twist_msg(hdr, linear, angular) -> TwistWithCovarianceStamped:
    m = TwistWithCovarianceStamped(header=hdr)
    m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z = map(float, linear)
    m.twist.twist.angular.x, m.twist.twist.angular.y, m.twist.twist.angular.z = map(float, angular)
    return m


def noisy_test_round(ds, seed: int):
    """The test round: its name, the round, the random stream (seed), and its poses with GPS/IMU noise drawn from it."""
    name = ds.split("test")[0]
    r = ds.rounds[name]
    rng = np.random.default_rng(seed)
    return name, r, rng, [GpsImuNoise().perturb(p, rng) for p in r.poses]


@pytest.fixture(scope="module")
def graph(tiny_dataset):
    rclpy.init()
    procs = [NodeProcess("map_server", {"map_path": str(tiny_dataset / "map")}),
             # every frame worked on however late (max_age_s 0): this module counts each one, floods included
             NodeProcess("renderer", {"tile_radius": 60.0, "refetch_distance": 10.0, **EVERY_FRAME}),
             # the images as a replay sends them, reliably: every one of the fuzz test's mutants must arrive
             # (best effort lost 3 to 7 of 1023 under load)
             NodeProcess("pose_cnn", {"threads": 1, "camera_reliability": "reliable", **EVERY_FRAME}),
             NodeProcess("pose_gru", {}),
             NodeProcess("segmenter", {"threads": 1, "prior_timeout_s": SEG_TIMEOUT_S,
                                       "camera_reliability": "reliable", **EVERY_FRAME})]
    yield from driven(tiny_dataset, procs)


def driven(dataset, procs):
    """A graph fixture's body: (the dataset, a Drive node, its executor, the processes), all torn down after."""
    node = Drive()
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    yield Dataset.load(dataset), node, ex, procs
    ex.shutdown()
    node.destroy_node()
    for proc in procs:
        stop(proc.p)
    rclpy.shutdown()


def test_a_noisy_drive_gets_a_refined_pose_for_every_frame_closer_than_the_noise(graph):
    ds, node, ex, procs = graph
    name, r, rng, noisy = noisy_test_round(ds, 0)
    assert spin_until(ex, lambda: node.count_subscribers("/dels3d/pose/cnn") > 1        # pose_gru and this node
                      and node.count_subscribers("/camera/image_raw") > 0, 30), [p.output for p in procs]
    node.bring_up(ex, ds, name, noisy[0], r.stamps_ns[0], procs,
                  lambda w: w in node.refined and w in node.seg, 30, 1.0)
    for k in range(len(r.frames)):
        node.frame(ds, name, k, noisy[k], r.stamps_ns[k])
        spin_until(ex, lambda s=r.stamps_ns[k]: s in node.refined, 5.0)
    # the loop moved on at each refined pose; a CNN pose delivered after it may still be queued here
    assert spin_until(ex, lambda: all(s in node.cnn and s in node.refined for s in r.stamps_ns), 10), (
        len(node.cnn), len(node.refined), procs[2].output[-2000:], procs[3].output[-2000:])

    def errors(poses):
        t = [translation_error(p, g) for p, g in zip(poses, r.poses, strict=True)]
        a = [np.rad2deg(rotation_error(p, g)) for p, g in zip(poses, r.poses, strict=True)]
        return np.median(t), np.median(a)
    got = {key: [conv.msg_to_pose(store[s].pose.pose) for s in r.stamps_ns]
           for key, store in (("cnn", node.cnn), ("refined", node.refined))}
    before, cnn, refined = errors(noisy), errors(got["cnn"]), errors(got["refined"])
    assert cnn[0] < before[0] and cnn[1] < before[1], (before, cnn)
    assert refined[0] < before[0] and refined[1] < before[1], (before, refined)
    # the GPS/IMU noise (up to 7.5 m, 15 deg) is believed: no frame refused by the renderer's gate
    gate = diagnostics(node, "gnss_gate", "renderer")
    assert int(gate.get("refused", 0)) == 0 and "relocalizations" not in gate, gate
    # nothing says where the camera sits: said once (SynthTown's camera poses need none)
    assert procs[1].output.count("camera mounting: none: camera_in_base_link unset") == 1
    # the refined trajectory for viewers: a nav_msgs/Path ending with the drive's refined poses
    assert spin_until(ex, lambda: node.path is not None and len(node.path.poses) >= len(r.frames), 5)
    tail = node.path.poses[-len(r.frames):]
    assert [p.header.stamp.sec * 10**9 + p.header.stamp.nanosec for p in tail] == list(r.stamps_ns)
    assert tail[-1].pose == node.refined[r.stamps_ns[-1]].pose.pose
    cov = np.array(node.refined[r.stamps_ns[-1]].pose.covariance).reshape(6, 6)
    assert np.all(np.linalg.eigvalsh(cov) > 0) and node.refined[r.stamps_ns[-1]].header.frame_id == "map"
    # the segmenter: every frame, with its stamp, from the label map rendered at the refined pose
    assert spin_until(ex, lambda: all(s in node.seg for s in r.stamps_ns), 20), (
        [k for k, s in enumerate(r.stamps_ns) if s not in node.seg], diagnostics(node, "segmenter"),
        procs[4].output[-2000:])
    correct = labelled = 0
    for k, s in enumerate(r.stamps_ns):
        ids = conv.msg_to_image(node.seg[s])
        assert node.seg[s].encoding == "mono8" and ids.shape == (256, 304)
        gt = cv2.resize(ds.labels(name, r.frames[k]), (304, 256), interpolation=cv2.INTER_NEAREST)
        correct, labelled = correct + int(((ids == gt) & (gt > 0)).sum()), labelled + int((gt > 0).sum())
    assert correct / labelled > 0.6, correct / labelled
    # (a warm-up image that lost its pose before every link matched may have gone alone: not counted here)
    assert spin_until(ex, lambda: "refined pose" in diagnostics(node, "segmenter").get("prior", ""), 5), \
        diagnostics(node, "segmenter")


def test_bad_frames_and_poses_are_dropped_counted_and_the_nodes_keep_running(graph):
    ds, node, ex, procs = graph
    name = ds.split("test")[0]
    r = ds.rounds[name]
    stamp = r.stamps_ns[-1] + 10**9
    sec, ns = divmod(stamp, 10**9)
    hdr = conv.header(conv.Time(sec=sec, nanosec=ns), "camera_optical")
    image = ds.image(name, r.frames[0])
    node.image_pub.publish(conv.image_to_msg(image[..., 0].astype(np.uint16), "16UC1", hdr))   # a depth image
    node.send(ds, r.poses[0], stamp)                                                          # its label map
    nan = PoseWithCovarianceStamped()
    nan.header = conv.header(hdr.stamp, "map")
    nan.pose.pose = conv.pose_to_msg(r.poses[0])
    nan.pose.pose.position.x = float("nan")
    cnn_in = node.create_publisher(PoseWithCovarianceStamped, "/dels3d/pose/cnn", 10)
    assert spin_until(ex, lambda: cnn_in.get_subscription_count() > 0, 10)
    cnn_in.publish(nan)

    def dropped(group):
        return int(diagnostics(node, group).get("dropped", 0)) >= 1
    assert spin_until(ex, lambda: dropped("pose_cnn") and dropped("pose_gru") and dropped("segmenter"),
                      SEG_TIMEOUT_S + 10), (procs[2].output[-1500:], procs[3].output[-1500:], procs[4].output[-1500:])
    # nothing came out for the bad frame: /dels3d/pose/cnn holds only this test's NaN pose for its stamp
    assert stamp not in node.refined and np.isnan(node.cnn[stamp].pose.pose.position.x)
    assert all(p.p.poll() is None for p in procs)
    assert stamp not in node.seg
    after = stamp + 10**8                                     # and the next good frame goes through
    node.frame(ds, name, 1, r.poses[1], after)
    assert spin_until(ex, lambda: after in node.refined and after in node.seg, 10)
    alone_before = int(diagnostics(node, "segmenter").get("without_prior", 0))
    alone = after + 10**8                                     # an image whose label map never comes
    sec, ns = divmod(alone, 10**9)
    node.image_pub.publish(conv.image_to_msg(image, "rgb8", conv.header(conv.Time(sec=sec, nanosec=ns), "camera")))
    assert spin_until(ex, lambda: alone in node.seg, SEG_TIMEOUT_S + 5)
    assert spin_until(ex, lambda: int(diagnostics(node, "segmenter").get("without_prior", 0)) > alone_before
                      and "image only" in diagnostics(node, "segmenter")["prior"], 5)


def test_through_a_gnss_outage_every_frame_gets_a_refined_pose_diagnostics_say_stale_and_it_locks_on_again(
        graph):
    ds, node, ex, procs = graph
    name, r, rng, noisy = noisy_test_round(ds, 1)
    offset = 1000 * 10**9                       # a drive of its own: the GRU starts again
    stamps = [s + offset for s in r.stamps_ns]
    outage = range(10, 20)                      # frames 0.7 s apart: each one past the 0.5 s timeout
    twists = OdometryNoise().draw(r.poses, np.asarray(r.stamps_ns) / 1e9, rng)

    def gnss_levels():
        return [(ord(s.level), s.message) for arr in node.diag for s in arr.status if s.name == "renderer: gnss"]
    for k in range(len(r.frames)):
        node.frame(ds, name, k, None if k in outage else noisy[k], stamps[k], twists[k])
        spin_until(ex, lambda s=stamps[k]: s in node.refined, 5.0)
        if k == outage[3]:
            assert spin_until(ex, lambda: diagnostics(node, "pose_gru").get("tracking") == "odometry + map", 3), \
                diagnostics(node, "pose_gru")
        if k == outage[-1]:
            assert spin_until(ex, lambda: any(lv[0] != 0 and "stale" in lv[1] for lv in gnss_levels()), 3), \
                gnss_levels()[-3:]
    missing = [k for k, s in enumerate(stamps) if s not in node.refined]
    assert not missing, (missing, diagnostics(node, "gnss", "renderer"), procs[1].output[-2000:])
    # the pose CNN's poses fused with the odometry hold the pose through the outage (how well: `dels3d eval
    # outage`, README); after it the graph locks on again
    def refined_error(k):
        return translation_error(conv.msg_to_pose(node.refined[stamps[k]].pose.pose), r.poses[k])
    assert np.median([refined_error(k) for k in outage]) < np.median([translation_error(noisy[k], r.poses[k])
                                                                       for k in outage])
    after = range(outage[-1] + 5, len(r.frames))
    assert np.median([refined_error(k) for k in after]) < np.median([translation_error(noisy[k], r.poses[k])
                                                                      for k in after])
    # GPS/IMU back: the stale condition clears
    assert spin_until(ex, lambda: gnss_levels() and gnss_levels()[-1][0] == 0, 3), gnss_levels()[-3:]
    assert int(diagnostics(node, "gnss", "renderer").get("predicted", 0)) >= len(outage)


def test_a_gnss_jump_is_refused_and_a_lasting_disagreement_relocalizes_the_graph_from_gnss(graph):
    ds, node, ex, procs = graph
    name, r, rng, noisy = noisy_test_round(ds, 4)
    stamps = [s + 2000 * 10**9 for s in r.stamps_ns]           # a drive of its own
    twists = OdometryNoise().draw(r.poses, np.asarray(r.stamps_ns) / 1e9, rng)
    jump, moved = range(8, 11), range(18, len(r.frames))        # frames 0.7 s apart: a 2.1 s jump; then for good
    away = np.array([30.0, 0.0, 0.0])
    sent = [Pose(p.q, p.t + away) if k in jump or k in moved else p for k, p in enumerate(noisy)]

    def gate_levels():
        return [(ord(s.level), s.message) for arr in node.diag for s in arr.status if s.name == "renderer: gnss_gate"]
    for k in range(len(r.frames)):
        node.frame(ds, name, k, sent[k], stamps[k], twists[k])
        # the next frame only once the renderer holds this one's refined pose: else, under load, its gate may
        # find no track younger than max_track_age_s (tiny's frames are 0.7 s apart) and believe the GPS/IMU
        assert spin_until(ex, lambda s=stamps[k]: s in node.refined and s in node.out and s in node.refined_render,
                          10.0), (k, procs[1].output[-3000:])
        if k == jump[-1]:
            assert spin_until(ex, lambda: any(lv[0] == 1 and "refused" in lv[1] for lv in gate_levels()), 3), \
                gate_levels()[-3:]

    def refined(k):
        return conv.msg_to_pose(node.refined[stamps[k]].pose.pose)

    def rendered_at_gnss(k):      # the coarse label map drawn at the GPS/IMU pose (before the road prior)
        return translation_error(conv.msg_to_pose(node.out[stamps[k]].input_pose), sent[k]) < 0.01
    errors = [round(translation_error(refined(k), r.poses[k]), 1) for k in range(len(r.frames))]
    # the jump: refused, the label maps drawn at the prediction, the graph does not follow it (the map holds it,
    # to within what tiny's frames 7 m apart allow), and within 2 s of its end it tracks as before
    assert not any(rendered_at_gnss(k) for k in jump) and all(rendered_at_gnss(k) for k in range(3, jump[0]))
    assert max(errors[k] for k in jump) < 15.0, errors
    assert max(errors[k] for k in range(jump[-1] + 4, moved[0])) < 10.0, errors
    # a disagreement that lasts gnss_lost_after_s (3 s = 5 frames): the graph says it is lost and relocalizes from
    # the GPS/IMU (here the wrong one: which of the two is lost, it cannot know; the camera may then disagree again)
    def gate():
        return diagnostics(node, "gnss_gate", "renderer")
    assert spin_until(ex, lambda: int(gate().get("relocalizations", 0)) >= 1, 3), gate()
    assert any(lv[0] == 1 and "lost" in lv[1] for lv in gate_levels()), gate_levels()[-5:]
    assert "relocalizing from GPS/IMU" in procs[1].output
    believed = [rendered_at_gnss(k) for k in moved]
    assert not any(believed[:4]) and believed[5], believed       # refused for 3 s, then believed


def _image_mutations(image_msg):
    """Images a camera driver gone wrong might send: every one must be refused."""
    def m(**fields):
        out = Image(header=image_msg.header, height=image_msg.height, width=image_msg.width,
                    encoding=image_msg.encoding, is_bigendian=0, step=image_msg.step, data=image_msg.data)
        for k, v in fields.items():
            setattr(out, k, v)
        return out
    return [m(encoding="yuv422"), m(encoding="16UC1"), m(step=image_msg.width), m(data=bytes(image_msg.data[:100])),
            m(width=100000, height=100000), m(width=0, height=0, step=0, data=b""), m(encoding="")]


def _pose_mutations(pose, hdr):
    """Poses no map holds: every one must be refused."""
    def m(x=None, q=None, frame=None):
        out = PoseWithCovarianceStamped(header=hdr if frame is None else conv.header(hdr.stamp, frame))
        out.pose.pose = conv.pose_to_msg(pose)
        if x is not None:
            out.pose.pose.position.x = x
        if q is not None:
            o = out.pose.pose.orientation
            o.x, o.y, o.z, o.w = q
        return out
    return [m(x=float("nan")), m(x=float("inf")), m(x=1e12), m(q=(0.0, 0.0, 0.0, 0.0)),
            m(q=(float("nan"), 0.0, 0.0, 1.0)), m(frame="base_link"), m(frame="utm")]


def test_thousands_of_mutated_messages_are_each_counted_and_every_valid_frame_between_them_is_processed(graph):
    from sensor_msgs.msg import CameraInfo

    ds, node, ex, procs = graph
    name, r, rng, noisy = noisy_test_round(ds, 2)
    stamps = [s + 2000 * 10**9 for s in r.stamps_ns]
    # writers as deep as the readers: a reliable keep-last writer of depth 10 drops what a loaded segmenter has not
    # acknowledged yet (the drive's own camera_info writer lost 16 of 1023 beside a hog)
    pubs = {"info": node.create_publisher(CameraInfo, "/camera/camera_info", 100),
            "gnss": node.create_publisher(PoseWithCovarianceStamped, "/gnss_imu/pose", 100), "image": node.image_pub,
            "cnn": node.create_publisher(PoseWithCovarianceStamped, "/dels3d/pose/cnn", 100),
            "coarse": node.create_publisher(LabelMap, "/dels3d/render/coarse", 100),
            "refined": node.create_publisher(LabelMap, "/dels3d/render/refined", 100),
            "twist": node.create_publisher(TwistWithCovarianceStamped, "/vehicle/twist", 100)}
    assert spin_until(ex, lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 10)
    counters = {"pose_cnn": ("pose_cnn", "pose_cnn"), "segmenter": ("segmenter", "segmenter"),
                "pose_gru": ("pose_gru", "pose_gru"), "renderer_pose": ("gnss", "renderer"),
                "renderer_info": ("inputs", "renderer")}

    def dropped():
        return {k: int(diagnostics(node, g, n).get("dropped", 0)) for k, (g, n) in counters.items()}
    before = dropped()
    sent = dict.fromkeys(counters, 0)
    for k in range(len(r.frames)):
        node.frame(ds, name, k, noisy[k], stamps[k])                     # a valid frame
        sec, ns = divmod(stamps[k] + 1, 10**9)                          # then its mutants, 1 ns later
        hdr = conv.header(conv.Time(sec=sec, nanosec=ns), "camera_optical")
        image = conv.image_to_msg(ds.image(name, r.frames[k]), "rgb8", hdr)
        pose_hdr = conv.header(hdr.stamp, "map")
        info = conv.camera_to_msg(ds.camera, hdr)
        bad_info = [CameraInfo(header=hdr, width=info.width, height=info.height, k=[float("nan")] * 9),
                    CameraInfo(header=hdr, width=0, height=0, k=info.k)]
        labels = conv.image_to_msg(np.zeros((128, 152), np.uint8), "mono8", hdr)
        bad_maps = [LabelMap(header=hdr, labels=conv.image_to_msg(np.zeros((128, 152, 3), np.uint8), "rgb8", hdr)),
                    LabelMap(header=hdr, labels=Image(header=hdr, height=128, width=152, encoding="mono8", step=10,
                                                       data=bytes(labels.data[:1280])))]
        batch = ([("image", m, ("pose_cnn", "segmenter")) for m in _image_mutations(image)]
                 + [("gnss", m, ("renderer_pose",)) for m in _pose_mutations(noisy[k], pose_hdr)]
                 + [("cnn", m, ("pose_gru",)) for m in _pose_mutations(noisy[k], pose_hdr)]
                 + [("info", m, ("renderer_info", "pose_cnn", "segmenter")) for m in bad_info]   # (they rectify)
                 + [("twist", twist_msg(conv.header(hdr.stamp, frame), v, w), ("renderer_info", "pose_gru"))
                    for frame, v, w in (("camera_optical", [float("nan"), 0, 0], [0, 0, 0]),
                                        ("camera_optical", [0, 0, 5.0], [0, float("inf"), 0]),
                                        ("camera_optical", [0, 0, 1e4], [0, 0, 0]),
                                        ("utm", [5.0, 0, 0], [0, 0, 0.1]))]      # neither base_link nor the camera
                 + [(topic, m, (who,)) for topic, who in (("coarse", "pose_cnn"), ("refined", "segmenter"))
                    for m in bad_maps])
        for _ in range(3):                                               # 31 frames x 3 x 35: 3255 mutants
            for topic, msg, who in batch:
                pubs[topic].publish(msg)
                for w in who:
                    sent[w] += 1
                ex.spin_once(timeout_sec=0.002)
        spin_until(ex, lambda s=stamps[k]: s in node.refined and s in node.seg, 5.0)
    assert all(p.p.poll() is None for p in procs), [p.output[-1500:] for p in procs]
    # a loaded node is still working through its queue: wait while its counts move, not a fixed time
    counted = lambda: all(dropped()[k] - before[k] >= sent[k] for k in sent) and all(    # noqa: E731
        s in node.refined and s in node.seg for s in stamps)
    spin_while_coming(ex, counted, lambda: (sum(dropped().values()), len(node.refined), len(node.seg)), 5.0)
    missing = [k for k, s in enumerate(stamps) if s not in node.refined or s not in node.seg]
    assert not missing, (missing, dropped())
    assert counted(), ({k: dropped()[k] - before[k] for k in sent}, sent)
    assert {k: dropped()[k] - before[k] for k in sent} == sent          # each refused once, nothing else refused
