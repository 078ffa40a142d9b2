"""pose_cnn with `align` as a real process over real DDS, beside map_server and the renderer: a noisy drive of a
town no network trained on (SynthTown tiny) comes out aligned, and /diagnostics says how each frame went."""

import numpy as np
import pytest
import rclpy
from node_process import EVERY_FRAME, NodeProcess, spin_until
from test_pose_nodes_dds import diagnostics, driven, noisy_test_round

from dels3d_ros.core.geometry import rotation_error, translation_error
from dels3d_ros.core.localization.odometry import OdometryNoise
from dels3d_ros.nodes import conversions as conv

pytestmark = pytest.mark.graph


@pytest.fixture(scope="module")
def graph(tiny_dataset):
    rclpy.init()
    # every frame counted: none skipped for having waited in a loaded suite (nodes/freshness.py)
    procs = [NodeProcess("map_server", {"map_path": str(tiny_dataset / "map")}),
             NodeProcess("renderer", {"tile_radius": 60.0, "refetch_distance": 10.0, **EVERY_FRAME}),
             NodeProcess("pose_cnn", {"threads": 1, "camera_reliability": "reliable", "align": True,
                                      "map_path": str(tiny_dataset / "map"), "tile_radius": 60.0, **EVERY_FRAME})]
    yield from driven(tiny_dataset, procs)


def test_the_aligned_pose_of_every_frame_is_far_closer_than_the_cnns_and_each_frame_is_counted(graph):
    ds, node, ex, procs = graph
    name, r, rng, noisy = noisy_test_round(ds, 0)
    assert spin_until(ex, lambda: node.count_subscribers("/camera/image_raw") > 0, 30), [p.output for p in procs]
    node.bring_up(ex, ds, name, noisy[0], r.stamps_ns[0], procs, lambda w: w in node.cnn, 60, 2.0)
    twists = OdometryNoise().draw(r.poses, np.asarray(r.stamps_ns) / 1e9, rng)     # the car's, camera frame
    for k in range(len(r.frames)):
        node.frame(ds, name, k, noisy[k], r.stamps_ns[k], twists[k])
        spin_until(ex, lambda s=r.stamps_ns[k]: s in node.cnn, 10.0)
    assert spin_until(ex, lambda: all(s in node.cnn for s in r.stamps_ns), 20), procs[2].output[-2000:]
    poses = [conv.msg_to_pose(node.cnn[s].pose.pose) for s in r.stamps_ns]
    t = np.median([translation_error(p, g) for p, g in zip(poses, r.poses, strict=True)])
    a = np.median([np.rad2deg(rotation_error(p, g)) for p, g in zip(poses, r.poses, strict=True)])
    # the pose CNN alone gives 2.8 m / 3.3 deg here (`dels3d eval pose --method cnn_w_semantic_it2`), the
    # alignment offline 0.11 m / 0.24 deg (`--method cnn_align_track`); the graph's stream differs by its warm-up
    assert t < 0.5 and a < 0.6, (t, a)
    cov = np.array(node.cnn[r.stamps_ns[-1]].pose.covariance).reshape(6, 6)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    assert spin_until(ex, lambda: sum(int(diagnostics(node, "alignment", "pose_cnn").get(m, 0))
                                      for m in ("track", "search", "fallback")) >= len(r.frames), 5)
    counts = diagnostics(node, "alignment", "pose_cnn")
    assert int(counts.get("track", 0)) > len(r.frames) // 2, counts
    assert float(counts["latency_median_ms"]) > 0
