"""The project's Fast DDS profile is what a node uses when the user has not chosen one."""

import subprocess
import time
from pathlib import Path

import pytest

from dels3d_ros.launch.processes import ros_env, start_node, stop

pytestmark = pytest.mark.graph

SHM = Path("/dev/shm")


def test_a_node_without_a_profile_of_its_own_gets_8_mb_shared_memory_segments():
    env = ros_env()
    env.pop("FASTDDS_DEFAULT_PROFILES_FILE", None)
    before = set(SHM.glob("fastdds_*"))
    proc = start_node("image_relay", env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 20
        sizes = []
        while time.monotonic() < deadline and not any(s >= 8 * 2**20 for s in sizes):
            time.sleep(0.1)
            sizes = [f.stat().st_size for f in set(SHM.glob("fastdds_*")) - before
                     if "port" not in f.name and not f.name.endswith("_el")]
        assert any(s >= 8 * 2**20 for s in sizes), sizes      # Fast DDS's default segment: 0.5 MB
    finally:
        stop(proc)
    out = proc.stdout.read()
    assert "XMLPARSER" not in out and "Error" not in out, out
