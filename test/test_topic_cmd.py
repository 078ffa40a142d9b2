"""`dels3d topic` against a real map_server process."""

import subprocess
import sys

import pytest
from node_process import NodeProcess

from dels3d_ros.launch.processes import stop

pytestmark = pytest.mark.graph

DELS3D = [sys.executable, "-m", "dels3d_ros.cli", "topic"]


@pytest.fixture(scope="module")
def server(tiny_dataset):
    proc = NodeProcess("map_server", {"map_path": str(tiny_dataset / "map")})
    assert proc.wait_for("serving"), proc.output
    yield proc
    stop(proc.p)


def run(*args):
    return subprocess.run([*DELS3D, *args], capture_output=True, text=True, timeout=60)


def test_topic_list_shows_the_map_topics_with_types_and_counts(server):
    res = run("list", "--wait", "5")          # discovery on a loaded 2-core machine can take seconds
    assert res.returncode == 0, res.stderr
    assert "/dels3d/map/info [dels3d_msgs/msg/MapInfo] 1 pub, 0 sub" in res.stdout


def test_topic_echo_prints_a_latched_message_with_long_arrays_shortened(server, tiny_dataset):
    from dels3d_ros.core.map.semantic_map import SemanticMap

    res = run("echo", "/dels3d/map/info", "--max-items", "2")
    assert res.returncode == 0, res.stderr
    assert f"num_points: {SemanticMap.load(tiny_dataset / 'map').num_points}" in res.stdout
    assert "items)" in res.stdout                               # 46 tiles, two shown


def test_topic_hz_measures_the_diagnostics_rate(server):
    res = run("hz", "/diagnostics", "--duration", "4")
    assert res.returncode == 0, res.stdout + res.stderr
    hz = float(res.stdout.split(": ")[1].split(" Hz")[0])
    assert 0.5 < hz < 2.0, res.stdout                           # map_server reports once a second


def test_a_topic_that_never_appears_is_an_error_naming_it(server):
    res = run("echo", "/no/such/topic", "--timeout", "2")
    assert res.returncode == 1 and "/no/such/topic" in res.stdout
