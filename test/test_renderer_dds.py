"""renderer and map_server as real processes over real DDS; this process plays the drive."""

import math
import time

import pytest
import rclpy
from node_process import NodeProcess, PosePlayer, spin_until
from rclpy.executors import SingleThreadedExecutor

from dels3d_ros.core.datasets.format import Dataset
from dels3d_ros.launch.processes import stop
from dels3d_ros.nodes import conversions as conv

pytestmark = pytest.mark.graph


@pytest.fixture(scope="module")
def graph(tiny_dataset):
    rclpy.init()
    server = NodeProcess("map_server", {"map_path": str(tiny_dataset / "map")})
    renderer = NodeProcess("renderer", {"tile_radius": 40.0, "refetch_distance": 10.0})
    node = PosePlayer()
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    yield Dataset.load(tiny_dataset), node, ex, server, renderer
    ex.shutdown()
    node.destroy_node()
    for proc in (renderer, server):
        stop(proc.p)
    rclpy.shutdown()


def drive(ds, node, ex, frames, wait=2.0, period=0.0):
    """Send the frames' poses, each after the last one's label map (or `wait`), at most one per `period` s."""
    r = ds.rounds["round_02"]
    for k in frames:
        t0 = time.monotonic()
        node.send(ds, r.poses[k], r.stamps_ns[k])
        spin_until(ex, lambda s=r.stamps_ns[k]: s in node.out, wait)
        spin_until(ex, lambda t0=t0: time.monotonic() - t0 >= period, period)
    return r


def until_seen(ds, node, ex, pose, first_stamp: int, seen, attempts: int = 20):
    """The pose sent as a new frame (stamps first_stamp, +1 ns, ...: a camera never repeats one) until
    seen(label map) holds; that label map, or None."""
    for stamp in range(first_stamp, first_stamp + attempts):
        node.send(ds, pose, stamp)
        if spin_until(ex, lambda s=stamp: s in node.out, 3) and seen(node.out[stamp]):
            return node.out[stamp]
        spin_until(ex, lambda: False, 0.5)
    return None


def test_label_maps_arrive_for_every_pose_with_its_stamp_and_tiles_follow_the_vehicle(graph):
    ds, node, ex, _, renderer = graph
    r = ds.rounds["round_02"]
    assert spin_until(ex, lambda: node.count_subscribers("/gnss_imu/pose") > 0, 20), renderer.output
    # warm-up, 10 s of camera time before the drive, until the tiles around the start have arrived
    assert until_seen(ds, node, ex, r.poses[0], r.stamps_ns[0] - 10 * 10**9, lambda m: m.coverage > 0.05), \
        renderer.output
    frames = list(range(len(r.frames)))
    # 10 frames/s: the tiny drive's frames are 7 m apart, so this is a vehicle at 70 m/s; tiles are
    # prepared beside the renders, which do not wait for them
    drive(ds, node, ex, frames, period=0.1)
    got = [node.out.get(r.stamps_ns[k]) for k in frames]
    assert all(m is not None for m in got)
    assert all(m.labels.width == 152 and m.labels.height == 128 and m.labels.encoding == "mono8" for m in got)
    # tiles were fetched as the pose moved around the loop: the frames see the map all the way round
    # (a render never waits for tiles, so a frame right after a tile boundary may see less)
    assert sum(m.coverage > 0.05 for m in got) >= 0.9 * len(got), [round(m.coverage, 2) for m in got]

    def tiles_received():
        return any(kv.key == "received" and int(kv.value) > 0 for arr in node.diag for s in arr.status
                   if s.name == "renderer: tiles" for kv in s.values)
    assert spin_until(ex, tiles_received, 5)

    def render_rate():
        vals = [{kv.key: kv.value for kv in s.values} for arr in node.diag for s in arr.status
                if s.name == "renderer: render_coarse"]
        return float(vals[-1].get("rate_hz", 0)) if vals else 0.0
    assert spin_until(ex, lambda: render_rate() > 2.0, 5), render_rate()     # (the warm-up re-sends faster)

def test_off_road_pose_is_moved_onto_the_road_and_flagged(graph):
    ds, node, ex, _, _ = graph
    r = ds.rounds["round_02"]
    pose = r.poses[5]
    off = conv.pose_to_msg(pose)
    off.position.y += 20.0      # from the first street into the middle of the block
    # the road prior applies once the grid's distance transform (a worker computes it) is ready
    assert spin_until(ex, lambda: node.count_subscribers("/gnss_imu/pose") > 0, 20)
    m = until_seen(ds, node, ex, off, r.stamps_ns[-1] + 10**9, lambda m: m.moved_to_road)   # after the drive
    assert m is not None and m.input_pose.position.y == pytest.approx(off.position.y)
    assert abs(m.pose.position.y - off.position.y) > 5.0


def test_bad_poses_are_dropped_counted_and_the_renderer_keeps_running(graph):
    ds, node, ex, _, renderer = graph
    r = ds.rounds["round_02"]

    def dropped(group, n):
        vals = [{kv.key: kv.value for kv in s.values} for arr in node.diag for s in arr.status
                if s.name == f"renderer: {group}"]
        return bool(vals) and int(vals[-1].get("dropped", 0)) >= n
    # one at a time, each until it is counted: camera_info is newest first, so a burst would replace the bad ones
    bad = conv.pose_to_msg(r.poses[3])
    bad.position.y = math.nan
    far_q = conv.pose_to_msg(r.poses[3])
    far_q.orientation.w = 3.0
    far = conv.pose_to_msg(r.poses[3])
    far.position.x = 1e30                     # finite, but no map is that large (overflowed the road prior)
    for n, (stamp, pose) in enumerate(((7, bad), (8, far_q), (9, far)), 1):
        node.send(ds, pose, stamp)
        assert spin_until(ex, lambda n=n: dropped("gnss", n), 10), renderer.output
    zero_focal = conv.camera_to_msg(ds.camera, conv.header(frame_id="camera_optical"))
    zero_focal.k = [0.0] * 9
    # finite and > 0, so once accepted: the next render raised OverflowError and the renderer exited
    tiny_focal = conv.camera_to_msg(ds.camera, conv.header(frame_id="camera_optical"))
    tiny_focal.k = [1e-300, 0.0, 303.5, 0.0, 1e-300, 255.5, 0.0, 0.0, 1.0]
    for n, info in enumerate((zero_focal, tiny_focal), 1):
        node.info_pub.publish(info)
        assert spin_until(ex, lambda n=n: dropped("inputs", n), 10), renderer.output
    node.send(ds, r.poses[3], 10)       # stamps far back (a looped replay): the GPS/IMU buffer starts again
    assert spin_until(ex, lambda: 10 in node.out, 10), renderer.output
    node.send(ds, r.poses[3], r.stamps_ns[3] + 2)
    assert spin_until(ex, lambda: r.stamps_ns[3] + 2 in node.out and 10 in node.out, 10), renderer.output
    assert node.out[10].camera_info.k[0] == pytest.approx(ds.camera.scaled(152, 128).fx)
    assert not {7, 8, 9} & set(node.out) and renderer.p.poll() is None
    assert "Traceback" not in renderer.output and "internal error" not in renderer.output


def test_a_restarted_map_server_is_survived(graph, tiny_dataset):
    ds, node, ex, server, renderer = graph
    stop(server.p)
    drive(ds, node, ex, [10, 11])               # renders go on from the tiles it holds
    r = ds.rounds["round_02"]
    assert r.stamps_ns[11] in node.out and renderer.p.poll() is None
    again = NodeProcess("map_server", {"map_path": str(tiny_dataset / "map")})
    try:
        assert until_seen(ds, node, ex, r.poses[20], r.stamps_ns[20], lambda m: m.coverage > 0.05)
        assert renderer.p.poll() is None
    finally:
        stop(again.p)

# A renderer SIGKILLed mid-drive and started again, map_server killed under load, and a recorder that keeps
# everything it received across both: test_end_to_end.py's `dels3d eval restarts` test.
