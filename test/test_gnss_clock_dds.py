"""A car's GPS/IMU over real DDS: a tiny drive exported as a car records it (base_link's poses at twice and at
half the camera's rate, stamped off the camera's; the camera mounted ahead of and above base_link), replayed into
map_server and the renderer, the mounting on the bag's /tf_static as robot_state_publisher gives it. Every camera
frame gets its coarse label map with the image's stamp, rendered at the GPS/IMU pose slerped to that stamp and
moved to the camera."""

import numpy as np
import pytest
import rclpy
from dels3d_msgs.msg import LabelMap
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovariance, PoseWithCovarianceStamped
from node_process import EVERY_FRAME, NodeProcess, spin_until, spin_while_coming
from rclpy.executors import SingleThreadedExecutor
from scipy.spatial.transform import Rotation, Slerp
from sensor_msgs.msg import CameraInfo
from tf2_msgs.msg import TFMessage

from dels3d_ros.core.bags import BagSource
from dels3d_ros.core.datasets.bag_export import CarRecording, GnssClock, export_round
from dels3d_ros.core.datasets.format import Dataset
from dels3d_ros.core.evaluation.drive_report import pose_of
from dels3d_ros.core.localization.mounting import Mounting
from dels3d_ros.core.stamps import stamp_ns
from dels3d_ros.launch.processes import stop
from dels3d_ros.nodes import conversions as conv
from dels3d_ros.nodes.qos import LATCHED

pytestmark = pytest.mark.graph

CAMERA_HZ = 1.35     # SynthTown tiny's frames are 0.74 s apart
# the camera 1.6 m ahead of base_link and 1.4 m above it, facing forward, pitched 3 deg down
OPTICAL = Rotation.from_euler("y", 3, degrees=True) * Rotation.from_matrix([[0, 0, 1], [-1, 0, 0], [0, -1, 0]])
MOUNT = [1.6, 0.0, 1.4, *map(float, OPTICAL.as_quat())]


@pytest.fixture(scope="module")
def graph(tiny_dataset):
    rclpy.init()
    ds = Dataset.load(tiny_dataset)
    r = ds.rounds[ds.split("test")[0]]
    warm_up_from = r.stamps_ns[-1] + 100 * 10**9
    node = rclpy.create_node("gnss_clock_test")
    node.maps, node.warm_ups, node.diag = {}, set(), []
    node.create_subscription(LabelMap, "/dels3d/render/coarse", lambda m: node.maps.setdefault(
        stamp_ns(m.header.stamp), m) if stamp_ns(m.header.stamp) < warm_up_from else node.warm_ups.add(
        stamp_ns(m.header.stamp)), 100)
    node.create_subscription(DiagnosticArray, "/diagnostics", node.diag.append, 50)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    server = NodeProcess("map_server", {"map_path": str(tiny_dataset / "map")})
    # SynthTown's slow camera: a pose may be 1.5 s from the next one
    # the mounting: /tf_static; the replay's camera_info reliably (a best-effort reader loses the first frames)
    renderer = NodeProcess("renderer", {"gnss_wait_s": 1.0, "gnss_max_gap_s": 2.0, "camera_reliability": "reliable",
                                        **EVERY_FRAME})      # every frame, however late: each is counted
    # The renderer's label-map writer matched to this listener before any drive: a loaded run rendered all 31
    # frames and the first two went out before the writer had matched this (volatile) reader. Only a label map
    # received shows it: a warm-up frame, 100 s after the drives (their stamps jump back: the track restarts).
    tf_static = node.create_publisher(TFMessage, "/tf_static", LATCHED)
    tf_static.publish(TFMessage(transforms=[conv.transform_msg(Mounting.from_list(MOUNT).pose, conv.Time(), "base_link",
                                                               "camera_optical")]))
    info, pose = node.create_publisher(CameraInfo, "/camera/camera_info", 10), \
        node.create_publisher(PoseWithCovarianceStamped, "/gnss_imu/pose", 10)
    tries: list[int] = []

    def warmed_up() -> bool:
        tries.append(warm_up_from + len(tries) * 10**8)        # a frame and its pose, each try
        stamp = tries[-1]
        hdr = conv.header(conv.Time(sec=stamp // 10**9, nanosec=stamp % 10**9), "map")
        pose.publish(PoseWithCovarianceStamped(header=hdr, pose=PoseWithCovariance(pose=conv.pose_to_msg(r.poses[0]))))
        info.publish(conv.camera_to_msg(ds.camera, conv.header(hdr.stamp, "camera_optical")))
        return spin_until(ex, lambda: len(node.warm_ups) > 0, 1.0)
    assert spin_until(ex, warmed_up, 60), renderer.output
    yield ds, node, ex, renderer
    for proc in (renderer, server):
        stop(proc.p)
    ex.shutdown()
    node.destroy_node()
    rclpy.shutdown()


def slerped(bag, stamp: int):
    """The camera's pose at `stamp` from the bag's two GPS/IMU poses around it (scipy's Slerp, not the code
    under test)."""
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_KILTED)
    poses = {}
    for m in BagSource(bag).messages(["/gnss_imu/pose"]):
        msg = ts.deserialize_cdr(m.data, m.msgtype)
        poses[stamp_ns(msg.header.stamp)] = pose_of(msg.pose.pose)
    stamps = sorted(poses)
    i = np.searchsorted(stamps, stamp)
    a, b = stamps[i - 1], stamps[i]
    s = (stamp - a) / (b - a)
    base = Slerp([0, 1], Rotation.from_quat([poses[a].q, poses[b].q]))([s])[0]
    camera = base * OPTICAL                                 # base_link's pose composed with the mounting
    return camera.as_quat(), (1 - s) * poses[a].t + s * poses[b].t + base.apply(MOUNT[:3])


@pytest.mark.parametrize("ratio, offset_ms", [(2.0, 37.0), (0.5, -13.0)])
def test_every_frame_is_rendered_at_its_stamp_from_gnss_on_its_own_clock(graph, tmp_path, ratio, offset_ms):
    ds, node, ex, renderer = graph
    name = ds.split("test")[0]
    bag = tmp_path / "drive"
    export_round(ds, name, bag, show_progress=False,
                 car=CarRecording(GnssClock(CAMERA_HZ * ratio, offset_ms), Mounting.from_list(MOUNT)))
    frames = [m.log_time_ns for m in BagSource(bag).messages(["/camera/camera_info"])]
    gnss = [m.log_time_ns for m in BagSource(bag).messages(["/gnss_imu/pose"])]
    assert not set(frames) & set(gnss) and abs(len(gnss) / len(frames) - ratio) < 0.15    # its own clock
    node.maps.clear()
    play = NodeProcess("bag_replay", {"bag_path": str(bag), "rate": 8.0, "wait_for_subscribers": 1,
                                      "wait_for_ready": "/dels3d/render/ready", "initial_pose_from": "/gnss_imu/pose",
                                      "topics": '["/tf_static", "/camera/camera_info", "/gnss_imu/pose"]'})
    try:
        assert spin_until(ex, lambda: play.p.poll() is not None, 120), play.output
        assert play.p.returncode == 0, play.output + renderer.output
        # a loaded renderer is still drawing the replay's last frames: wait while they come, not a fixed time
        assert spin_while_coming(ex, lambda: set(node.maps) >= set(frames), lambda: len(node.maps), 5.0), (
            f"{len(node.maps)} of {len(frames)}; missing {[i for i, s in enumerate(frames) if s not in node.maps]}"
            f"\n{last_diagnostics(node.diag)}\n{play.output}\n{renderer.output}")
    finally:
        stop(play.p)
    for stamp in frames:
        q, t = slerped(bag, stamp)
        got = node.maps[stamp].input_pose
        np.testing.assert_allclose([got.position.x, got.position.y, got.position.z], t, atol=1e-6)
        assert abs(np.dot([got.orientation.x, got.orientation.y, got.orientation.z, got.orientation.w], q)) \
            == pytest.approx(1.0, abs=1e-9)
    assert set(node.maps) == set(frames)                 # one label map a frame, none for a GPS/IMU stamp
    assert "camera mounting: /tf_static" in renderer.output and "camera mounting: none" not in renderer.output
    gnss_diag = last_diagnostics(node.diag)["renderer: gnss"]
    assert "predicted" not in gnss_diag and "dropped" not in gnss_diag, gnss_diag


def last_diagnostics(arrays: list[DiagnosticArray]) -> dict[str, dict[str, str]]:
    """Each status name's last values."""
    return {s.name: {kv.key: kv.value for kv in s.values} for arr in arrays for s in arr.status}
