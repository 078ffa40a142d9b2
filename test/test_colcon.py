import os
import subprocess
import sys
from pathlib import Path

import pytest

from dels3d_ros.launch.processes import ros_env

pytestmark = pytest.mark.tools

ROOT = Path(__file__).resolve().parents[1]


def test_colcon_builds_both_packages_with_the_venv_as_underlay(tmp_path):
    env = ros_env()
    env["CMAKE_PREFIX_PATH"] = env["AMENT_PREFIX_PATH"]
    colcon = Path(sys.prefix) / "bin/colcon"
    res = subprocess.run([str(colcon), "--log-base", str(tmp_path / "log"), "build", "--base-paths", str(ROOT),
                          str(ROOT / "dels3d_msgs"), "--build-base", str(tmp_path / "build"),
                          "--install-base", str(tmp_path / "install"), "--cmake-args", "-DBUILD_TESTING=OFF"],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    install = tmp_path / "install"
    exe = install / "dels3d_ros/lib/dels3d_ros/map_server"
    assert os.access(exe, os.X_OK)
    assert (install / "dels3d_ros/share/ament_index/resource_index/packages/dels3d_ros").is_file()
    # The installed executable runs against the overlay and reports a bad parameter cleanly.
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(install / "dels3d_ros"), str(install / "dels3d_msgs"),
                                                env["AMENT_PREFIX_PATH"]])
    run = subprocess.run([str(exe), "--ros-args", "-p", f"map_path:={tmp_path / 'none'}"], env=env,
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "does not exist" in run.stderr
