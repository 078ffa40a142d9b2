"""Under overload the graph sheds, it does not queue (issue 37): map_server, renderer, pose_cnn, pose_gru and
segmenter as real processes over DDS beside two CPU hogs, fed frames far faster than 2 cores can take them."""

import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import PoseWithCovarianceStamped
from node_process import NodeProcess, spin_until
from test_pose_nodes_dds import diagnostics, driven, noisy_test_round

from dels3d_ros.core.stamps import stamp_ns
from dels3d_ros.launch.processes import stop

pytestmark = pytest.mark.graph

RATE = 40.0           # frames a second: several times what the graph does here
REPEATS = 6           # the test drive this many times over, each under stamps of its own
MAX_AGE_S = 0.3


@pytest.fixture(scope="module")
def graph(tiny_dataset):
    rclpy.init()
    fresh = {"max_age_s": MAX_AGE_S}
    procs = [NodeProcess("map_server", {"map_path": str(tiny_dataset / "map")}),
             NodeProcess("renderer", {"tile_radius": 60.0, "refetch_distance": 10.0, **fresh}),
             NodeProcess("pose_cnn", {"threads": 1, "camera_reliability": "reliable", **fresh}),
             NodeProcess("pose_gru", {}),
             NodeProcess("segmenter", {"threads": 1, "camera_reliability": "reliable", **fresh})]
    yield from driven(tiny_dataset, procs)


def test_beside_two_cpu_hogs_an_overfed_graph_skips_stale_frames_and_keeps_its_latency_bounded(graph):
    ds, node, ex, procs = graph
    name, r, rng, noisy = noisy_test_round(ds, 0)
    assert spin_until(ex, lambda: node.count_subscribers("/camera/image_raw") > 0, 30), [p.output for p in procs]
    node.bring_up(ex, ds, name, noisy[0], r.stamps_ns[0], procs, lambda w: w in node.refined, 90, 3.0)
    # when pose_gru published each refined pose (its DDS source timestamp, the wall clock this process shares):
    # the graph's latency, whatever this loaded process's own queue adds before it reads the message
    published: dict[int, int] = {}
    node.create_subscription(PoseWithCovarianceStamped, "/dels3d/pose/refined", lambda m, info: published.setdefault(
        stamp_ns(m.header.stamp), info["source_timestamp"]), 500)
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    sent: dict[int, int] = {}

    def spin_until_time(t_end: float) -> None:
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.005)
    try:
        t0 = time.monotonic()
        for j in range(REPEATS):
            for k in range(len(r.frames)):
                stamp = r.stamps_ns[k] + j * 100 * 10**9
                spin_until_time(t0 + len(sent) / RATE)
                sent[stamp] = time.time_ns()
                node.frame(ds, name, k, noisy[k], stamp)
        spin_until_time(time.monotonic() + 5.0)
    finally:
        for h in hogs:
            stop(h)
    got = [s for s in sent if s in published]
    latency = np.array([published[s] - sent[s] for s in got]) * 1e-9
    skipped = {n: int(diagnostics(node, g, n).get("skipped", 0))
               for n, g in (("pose_cnn", "pose_cnn"), ("segmenter", "segmenter"), ("renderer", "render_coarse"))}
    print(f"refined: {len(got)} of {len(sent)}, latency p50 / p95 {np.percentile(latency, [50, 95])} s, "
          f"skipped {skipped}")
    # measured here: 84 of 186 refined, p50 / p95 0.46 / 0.57 s; with max_age_s 0 every frame queues behind the
    # ones before it, 186 of 186 refined at 2.5 / 3.8 s, and a longer drive waits for its whole backlog
    assert len(got) >= 5 and np.percentile(latency, 95) < 1.5, (np.percentile(latency, [50, 95]), len(got), skipped)
    assert sum(skipped.values()) > 0, skipped
    # not asserted: that a refined pose comes within the drive's last second. Inside the whole suite pose_cnn
    # skipped 152-156 of 186 and the last refined pose came 1-3 s before the end (alone: 74-84 refined)
