"""Camera images over real DDS as a car's camera sends them: JPEG (image_transport's compressed publisher) into the
segmenter with image_transport compressed, each segmented under its stamp, a JPEG that does not decode dropped
and counted, a publisher of an incompatible QoS or only of the other transport named with what to set; and a
distorted camera (camera_info's D) rectified before it is segmented, like its ideal twin."""

import cv2
import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from node_process import NodeProcess, spin_until
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from dels3d_ros.core.datasets.format import Dataset
from dels3d_ros.core.stamps import stamp_ns
from dels3d_ros.launch.processes import stop
from dels3d_ros.nodes import conversions as conv

pytestmark = pytest.mark.graph


def test_jpeg_images_are_segmented_under_their_stamps_and_a_corrupt_one_is_dropped_and_counted(tiny_dataset):
    ds = Dataset.load(tiny_dataset)
    name = ds.split("test")[0]
    frames = ds.rounds[name].frames[:3]
    rclpy.init()
    node = rclpy.create_node("compressed_test")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    seg: dict[int, Image] = {}
    diag: list[DiagnosticArray] = []
    node.create_subscription(Image, "/dels3d/segmentation", lambda m: seg.setdefault(stamp_ns(m.header.stamp), m), 10)
    node.create_subscription(DiagnosticArray, "/diagnostics", diag.append, 10)
    pub = node.create_publisher(CompressedImage, "/camera/image_raw/compressed",
                                QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    segmenter = NodeProcess("segmenter", {"image_transport": "compressed", "camera_reliability": "reliable",
                                          "prior_timeout_s": 0.2})

    def jpeg(k: int, stamp: int, corrupt: bool = False) -> CompressedImage:
        ok, data = cv2.imencode(".jpg", ds.image(name, frames[k])[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
        sec, ns = divmod(stamp, 10**9)
        return CompressedImage(header=conv.header(conv.Time(sec=sec, nanosec=ns), "camera_optical"), format="jpeg",
                               data=data.tobytes()[: 200 if corrupt else None])

    def dropped() -> int:
        vals = [{kv.key: kv.value for kv in s.values} for arr in diag for s in arr.status
                if s.name == "segmenter: segmenter"]
        return int(vals[-1].get("dropped", 0)) if vals else 0
    try:
        assert spin_until(ex, lambda: pub.get_subscription_count() > 0, 30), segmenter.output
        pub.publish(jpeg(0, 10**9 - 1, corrupt=True))
        stamps = [10**9 + k * 10**8 for k in range(len(frames))]
        for k, stamp in enumerate(stamps):
            pub.publish(jpeg(k, stamp))
        assert spin_until(ex, lambda: set(stamps) <= set(seg), 30), (sorted(seg), segmenter.output)
        assert spin_until(ex, lambda: dropped() == 1, 5), (dropped(), segmenter.output)
        assert "does not decode" in segmenter.output
        for k, stamp in enumerate(stamps):      # the image alone (no label map): still mostly right
            ids = conv.msg_to_image(seg[stamp])
            truth = cv2.resize(ds.labels(name, frames[k]), ids.shape[::-1], interpolation=cv2.INTER_NEAREST)
            assert ((ids == truth) & (truth > 0)).sum() / (truth > 0).sum() > 0.5
        assert 10**9 - 1 not in seg and segmenter.p.poll() is None
        # a best-effort driver beside it cannot reach this reliable reader: the node says what to set
        node.create_publisher(CompressedImage, "/camera/image_raw/compressed",
                              QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))

        def told() -> list[str]:
            return [s.message for arr in diag for s in arr.status
                    if s.name == "segmenter: camera" and s.level == DiagnosticStatus.WARN]
        assert spin_until(ex, told, 15), segmenter.output
        assert "set camera_reliability: best_effort" in told()[-1] and "RELIABILITY" in told()[-1], told()[-1]
        assert segmenter.output.count("offers a QoS this node cannot take") == 1
    finally:
        stop(segmenter.p)
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown()


def test_a_distorted_camera_is_rectified_and_segmented_like_its_ideal_twin(tiny_dataset):
    from dels3d_ros.core.distortion import Lens, remap

    ds = Dataset.load(tiny_dataset)
    name = ds.split("test")[0]
    image = ds.image(name, ds.rounds[name].frames[2])
    lens = Lens("plumb_bob", (-0.25, 0.0, 0.0, 0.0, 0.0))
    distorted = remap(image, lens.distort_maps(ds.camera))
    rclpy.init()
    node = rclpy.create_node("distortion_test")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    seg: dict[int, Image] = {}
    node.create_subscription(Image, "/dels3d/segmentation", lambda m: seg.setdefault(stamp_ns(m.header.stamp), m), 10)
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    image_pub = node.create_publisher(Image, "/camera/image_raw", reliable)
    info_pub = node.create_publisher(CameraInfo, "/camera/camera_info", reliable)
    segmenter = NodeProcess("segmenter", {"camera_reliability": "reliable", "prior_timeout_s": 0.2})

    def frame(stamp: int, pixels, d) -> np.ndarray:
        """camera_info with D = d, then the image; the segmentation once it comes."""
        hdr = conv.header(conv.Time(sec=stamp // 10**9, nanosec=stamp % 10**9), "camera_optical")
        info = conv.camera_to_msg(ds.camera, hdr)
        info.d = list(d)
        info_pub.publish(info)
        spin_until(ex, lambda: False, 0.5)
        image_pub.publish(conv.image_to_msg(pixels, "rgb8", hdr))
        assert spin_until(ex, lambda: stamp in seg, 20), segmenter.output
        return conv.msg_to_image(seg[stamp])
    try:
        assert spin_until(ex, lambda: image_pub.get_subscription_count() > 0
                          and info_pub.get_subscription_count() > 0, 30), segmenter.output
        twin = frame(10**9, image, [0.0] * 5)
        rectified = frame(2 * 10**9, distorted, lens.d)
        unrectified = frame(3 * 10**9, distorted, [0.0] * 5)      # the same pixels, the lens not said
        h, w = twin.shape
        inner = (slice(h // 6, -h // 6), slice(w // 6, -w // 6))     # the corners fall outside a barrel lens
        agree = (rectified[inner] == twin[inner]).mean()
        assert agree > 0.9 and agree > (unrectified[inner] == twin[inner]).mean() + 0.05, (
            agree, (unrectified[inner] == twin[inner]).mean())
    finally:
        stop(segmenter.p)
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown()


def test_a_camera_of_another_aspect_is_refused_at_configure_and_else_at_its_first_frame_not_frame_by_frame(
        tiny_dataset):
    ds = Dataset.load(tiny_dataset)
    four_three = ds.camera.scaled(640, 480)                 # the weights: 608x512 cameras (152x128, 304x256)
    rclpy.init()
    node = rclpy.create_node("aspect_test")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    diag: list[DiagnosticArray] = []
    node.create_subscription(DiagnosticArray, "/diagnostics", diag.append, 10)
    seg: list[Image] = []
    node.create_subscription(Image, "/dels3d/segmentation", seg.append, 10)
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    info_pub = node.create_publisher(CameraInfo, "/camera/camera_info", reliable)
    image_pub = node.create_publisher(Image, "/camera/image_raw", reliable)
    hdr = conv.header(conv.Time(sec=1, nanosec=0), "camera_optical")
    driver = node.create_timer(0.05, lambda: info_pub.publish(conv.camera_to_msg(four_three, hdr)))
    procs = []
    try:
        # a camera driver already publishing: the pose CNN refuses it at configure and says how to train for it
        pose_cnn = NodeProcess("pose_cnn", {"camera_info_wait_s": 5.0})
        procs.append(pose_cnn)
        assert spin_until(ex, lambda: pose_cnn.p.poll() is not None, 60), pose_cnn.output
        assert pose_cnn.p.returncode == 2, pose_cnn.output
        assert "camera 640x480 (aspect 1.333)" in pose_cnn.output and "(aspect 1.188)" in pose_cnn.output
        assert "dels3d train pose-cnn DATASET --size 152x114" in pose_cnn.output
        # a camera that starts after the node: refused at its first frame, once, then each frame counted
        driver.cancel()
        segmenter = NodeProcess("segmenter", {"camera_reliability": "reliable", "camera_info_wait_s": 0.2,
                                              "prior_timeout_s": 0.1})
        procs.append(segmenter)
        assert spin_until(ex, lambda: image_pub.get_subscription_count() > 0, 60), segmenter.output
        pixels = np.zeros((480, 640, 3), np.uint8)
        for k in range(3):
            image_pub.publish(conv.image_to_msg(pixels, "rgb8", conv.header(conv.Time(sec=2 + k), "camera_optical")))

        def status():
            found = [s for arr in diag for s in arr.status if s.name == "segmenter: segmenter"]
            return found[-1] if found else None
        assert spin_until(ex, lambda: status() is not None and {kv.key: kv.value for kv in status().values}
                          .get("refused_camera") == "3", 20), (status(), segmenter.output)
        assert ord(status().level) == ord(DiagnosticStatus.ERROR) and "camera refused" in status().message
        assert segmenter.output.count("camera refused") == 1 and "frame dropped" not in segmenter.output
        assert not seg and segmenter.p.poll() is None
    finally:
        for proc in procs:
            stop(proc.p)
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown()


def test_a_compressed_only_bag_through_the_default_params_gets_the_transport_to_set_in_diagnostics(tiny_dataset,
                                                                                                     tmp_path):
    from node_process import run_cli

    from dels3d_ros.launch.stack import StackConfig

    ds = Dataset.load(tiny_dataset)
    bag = tmp_path / "car"            # as a car records it: JPEG on /camera/image_raw/compressed only
    run = run_cli(["bag", "export", str(tiny_dataset), "--round", ds.split("test")[0], "--out", str(bag), "--car"],
                  120)
    assert run.returncode == 0, run.stderr
    default = {s.name: s.params_file for s in StackConfig.load().nodes}["segmenter"]     # the stack's own file
    rclpy.init()
    node = rclpy.create_node("transport_hint_test")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    hints: list[DiagnosticStatus] = []
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: hints.extend(
        s for s in m.status if s.name == "segmenter: camera" and s.level == DiagnosticStatus.WARN), 10)
    segmenter = NodeProcess("segmenter", {}, default)
    replay = None
    try:
        assert segmenter.wait_for("segment CNN from", 60), segmenter.output
        replay = NodeProcess("bag_replay", {"bag_path": str(bag), "loop": True})
        assert spin_until(ex, lambda: hints, 30), segmenter.output
        assert "image_transport: compressed" in hints[-1].message, hints[-1].message
        assert "dels3d stack segmenter.image_transport:=compressed" in hints[-1].message
        assert segmenter.output.count("nothing publishes /camera/image_raw") == 1, "said once, kept in /diagnostics"
        assert segmenter.p.poll() is None
    finally:
        if replay is not None:
            stop(replay.p)
        stop(segmenter.p)
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown()
