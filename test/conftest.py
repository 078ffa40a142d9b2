import os
import random
import sys

import pytest

from dels3d_ros.nodes.dds import use_project_profile

# Keep DDS traffic on loopback and apart from other test runs on this machine, and each pytest-xdist worker
# (gw0, gw1, ...: they inherit the controller's environment) on a domain of its own.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("DELS3D_TEST_DOMAIN_BASE", os.environ.get("ROS_DOMAIN_ID")
                      or str(random.Random(os.getpid()).randint(1, 90)))
os.environ["ROS_DOMAIN_ID"] = str(int(os.environ["DELS3D_TEST_DOMAIN_BASE"])
                                  + int(os.environ.get("PYTEST_XDIST_WORKER", "gw0")[2:] or 0))
# The same Fast DDS profile as the project's processes, for this process's test nodes too.
use_project_profile()
# The ament index must see this venv (the Makefile exports it; plain `pytest` may not have it).
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)


@pytest.fixture(scope="session")
def small_map(tmp_path_factory):
    """A 120 m street-grid map in 30 m tiles, written once per test session."""
    from dels3d_ros.cli.map_cmd import write_simple_map

    path = tmp_path_factory.mktemp("maps") / "small"
    write_simple_map(path, points=60_000, extent=120.0, tile_size=30.0, seed=1)
    return path


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """SynthTown `tiny`, seed 0, generated once per test session (about 7 s)."""
    from dels3d_ros.cli.synth_cmd import ensure_dataset

    return ensure_dataset("tiny", 0, tmp_path_factory.mktemp("synth") / "tiny", quiet=True)


@pytest.fixture(scope="session")
def drive_bag(tiny_dataset, tmp_path_factory):
    """The tiny dataset's test round exported as a rosbag2/MCAP drive bag."""
    import subprocess

    out = tmp_path_factory.mktemp("bags") / "drive"
    subprocess.run([sys.executable, "-m", "dels3d_ros.cli", "bag", "export", str(tiny_dataset), "--out", str(out)],
                   check=True, capture_output=True, timeout=300)
    return out
