"""map_server as a real process, talking over real DDS on loopback to this test process."""

import math
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from ament_index_python.packages import get_package_prefix
from diagnostic_msgs.msg import DiagnosticArray
from node_process import NodeProcess
from rclpy.executors import SingleThreadedExecutor

from dels3d_ros.core.map.semantic_map import SemanticMap
from dels3d_ros.launch.processes import node_executable, ros_env, stop
from dels3d_ros.nodes.map_client import MapClient

pytestmark = pytest.mark.graph


@pytest.fixture(scope="module")
def ros():
    rclpy.init()
    yield
    rclpy.shutdown()


@pytest.fixture(scope="module")
def server(ros, small_map):
    proc = NodeProcess("map_server", {"map_path": str(small_map), "viewer_voxel_size": 1.0})
    assert proc.wait_for("serving"), proc.output
    yield proc
    assert stop(proc.p) == 0, proc.output


@pytest.fixture
def client(server):
    node = MapClient("test_map_client")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    yield node, ex
    ex.shutdown()
    node.destroy_node()


def test_executables_resolve_like_ros2_run(monkeypatch):
    # ros2 run: ament index -> <prefix>/lib/<package>/<executable>
    monkeypatch.setenv("AMENT_PREFIX_PATH", ros_env()["AMENT_PREFIX_PATH"])
    prefix = Path(get_package_prefix("dels3d_ros"))
    exe = node_executable("map_server")
    assert exe == prefix / "lib/dels3d_ros/map_server" and os.access(exe, os.X_OK)
    assert (prefix / "share/dels3d_ros/package.xml").is_file()
    with pytest.raises(FileNotFoundError, match="no_such_node"):
        node_executable("no_such_node")


def test_late_subscriber_still_receives_the_latched_map(server, client, small_map):
    node, ex = client
    time.sleep(1.0)   # the server published well before this subscriber existed
    assert node.wait_for_map(ex, 20.0)
    smap = SemanticMap.load(small_map)
    assert node.info.num_points == smap.num_points
    assert sorted(t.id for t in node.info.tiles) == sorted(smap.tiles)
    assert node.cloud.width == node.info.num_points_published and 0 < node.cloud.width < smap.num_points
    assert node.info.road_resolution == smap.road_resolution > 0
    by_id = {c.id: c for c in node.info.classes}
    assert by_id[9].name == "light-pole" and by_id[9].loss_weight == 100.0
    assert by_id[9].splat_size == pytest.approx(smap.splat_sizes[9], abs=1e-6)


def test_tile_service_returns_exactly_the_tiles_in_the_radius_and_the_drop_list(server, client, small_map):
    node, ex = client
    smap = SemanticMap.load(small_map)
    held: set[str] = set()
    for cx, cy, r in [(10, 10, 15), (60, 30, 25), (110, 100, 30), (110, 100, 0), (60, 60, 200)]:
        res = node.fetch_tiles(ex, (cx, cy), r)
        want = set(smap.tiles_in_radius((cx, cy), r))
        assert res.success, res.message
        assert {t.id for t in res.new_tiles} == want - held
        assert set(res.ids_to_remove) == held - want
        held = set(node.tiles)
        assert held == want
    for tid, (xyz, labels) in node.tiles.items():
        assert np.array_equal(xyz, smap.tiles[tid].xyz) and np.array_equal(labels, smap.tiles[tid].labels)


def test_a_large_area_comes_in_answers_of_at_most_max_points_nearest_tiles_first(server, client, small_map):
    node, ex = client
    smap = SemanticMap.load(small_map)
    center, budget = (60.0, 60.0), 30_000
    want = set(smap.tiles_in_radius(center, 200.0))
    answers = []
    while True:
        res = node.fetch_tiles(ex, center, 200.0, max_points=budget)
        assert res.success, res.message
        answers.append([t.id for t in res.new_tiles])
        assert sum(t.cloud.width for t in res.new_tiles) <= budget or len(res.new_tiles) == 1
        assert res.tiles_left == len(want - set(node.tiles))
        if not res.tiles_left:
            break
    assert len(answers) > 2 and set(node.tiles) == want
    order = [tid for a in answers for tid in a]

    def distance(tid):
        x0, y0, x1, y1 = smap.tiles[tid].cell_bounds(smap.tile_size)
        return math.hypot((x0 + x1) / 2 - center[0], (y0 + y1) / 2 - center[1])
    assert [distance(t) for t in order] == sorted(distance(t) for t in order)


def test_bad_tile_requests_get_an_error_and_the_server_keeps_serving(server, client):
    node, ex = client
    diag = []
    node.create_subscription(DiagnosticArray, "/diagnostics", diag.append, 10)
    for center, radius, why in [((math.nan, 0.0), 10.0, "finite"), ((0.0, 0.0), -5.0, "radius")]:
        res = node.fetch_tiles(ex, center, radius)
        assert not res.success and why in res.message and not res.new_tiles
    assert node.fetch_tiles(ex, (60.0, 60.0), 10.0).success
    assert server.p.poll() is None
    deadline = time.monotonic() + 10
    errors = 0
    while time.monotonic() < deadline and errors < 2:
        ex.spin_once(timeout_sec=0.1)
        for arr in diag:
            for s in arr.status:
                if s.name == "map_server: tile_service":
                    errors = int({kv.key: kv.value for kv in s.values}["errors"])
    assert errors >= 2


def test_a_bad_tile_is_refused_and_counted_and_the_rest_served_and_an_unusable_map_stops_the_server(
        ros, small_map, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(small_map, bad)
    doc = yaml.safe_load((bad / "map.yaml").read_text())
    doc["tiles"][0]["points"] += 1                       # the index and the file disagree
    (bad / "map.yaml").write_text(yaml.safe_dump(doc))
    truncated = bad / doc["tiles"][1]["file"]
    truncated.write_bytes(truncated.read_bytes()[:-100])
    proc = NodeProcess("map_server", {"map_path": str(bad)})
    assert proc.wait_for("viewer cloud:"), proc.output  # every tile read once, between answers
    out = proc.output
    assert f"{doc['tiles'][0]['file']}: field points" in out and truncated.name in out and "Traceback" not in out
    n = len(doc["tiles"])
    assert f"from {n - 2} tiles" in out, out              # served without the two
    assert stop(proc.p) == 0, proc.output
    (bad / "map.yaml").write_text("format: dels3d-map\nversion: 7\n")
    proc = NodeProcess("map_server", {"map_path": str(bad)})
    assert proc.p.wait(30) == 2
    assert "field version: 7 is not supported" in proc.output and "Traceback" not in proc.output
    missing = NodeProcess("map_server", {"map_path": str(tmp_path / "nowhere")})
    assert missing.p.wait(30) == 2
    assert "does not exist" in missing.output


def test_a_map_without_a_road_prior_is_served_with_the_road_prior_off(ros, small_map, tmp_path):
    roadless = tmp_path / "roadless"
    shutil.copytree(small_map, roadless)
    doc = yaml.safe_load((roadless / "map.yaml").read_text())
    doc["road_resolution"] = None
    for entry in doc["tiles"]:
        if entry.pop("road", None):
            (roadless / "tiles" / f"{entry['id']}.road.npy").unlink()
    (roadless / "map.yaml").write_text(yaml.safe_dump(doc))
    proc = NodeProcess("map_server", {"map_path": str(roadless)})
    assert proc.wait_for(f"serving {roadless}:"), proc.output       # configured (the warning says "serving" too)
    assert "no road prior" in proc.output and "road prior off" in proc.output
    assert stop(proc.p) == 0, proc.output


def test_hundreds_of_mutated_tile_requests_are_each_refused_or_answered_and_counted(server, client):
    from dels3d_msgs.srv import GetTiles

    node, ex = client
    diag = []
    node.create_subscription(DiagnosticArray, "/diagnostics", diag.append, 10)
    service = node.create_client(GetTiles, "/dels3d/map/get_tiles")
    assert service.wait_for_service(timeout_sec=10)
    rng = np.random.default_rng(0)
    refused = 0
    for k in range(300):
        req = GetTiles.Request(radius=float(rng.choice([10.0, 0.0, 1e9, -1.0, math.nan, math.inf])),
                               max_points=int(rng.choice([0, 1000, 2**31 - 1])),
                               cached_ids=[f"junk/{j}" for j in range(int(rng.integers(0, 3000)))] if k % 7 == 0
                               else [])
        req.center.x, req.center.y = (float(v) for v in rng.choice([0.0, 60.0, -1e300, math.nan, math.inf], 2))
        if req.max_points == 0 and req.radius == 1e9:
            req.max_points = 1000             # the whole map in one answer is valid, but slow to send 300 times
        future = service.call_async(req)
        ex.spin_until_future_complete(future, timeout_sec=10)
        res = future.result()
        valid = math.isfinite(req.center.x) and math.isfinite(req.center.y) and math.isfinite(req.radius) \
            and req.radius >= 0
        assert res.success == valid, (req.center, req.radius, res.message)
        if valid:      # every id it does not hold is to be dropped
            assert set(req.cached_ids) <= set(res.ids_to_remove)
        refused += not valid
    assert server.p.poll() is None and refused > 50

    def errors_counted():
        vals = [{kv.key: kv.value for kv in s.values} for arr in diag for s in arr.status
                if s.name == "map_server: tile_service"]
        return int(vals[-1]["errors"]) if vals else 0
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and errors_counted() < refused:
        ex.spin_once(timeout_sec=0.1)
    assert errors_counted() >= refused          # (the earlier test's refusals count too)
