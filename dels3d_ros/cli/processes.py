"""Finding and starting node executables the way `ros2 run` does (ament index -> lib/<pkg>/<exe>)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

PACKAGE = "dels3d_ros"
# its executables whose node is a lifecycle node (nodes/managed.ManagedNode; a test checks the list)
LIFECYCLE_NODES = ("map_server", "renderer", "pose_cnn", "pose_gru", "segmenter")


def ros_env() -> dict[str, str]:
    """The environment for node processes: this prefix on the ament index path."""
    env = dict(os.environ)
    paths = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if sys.prefix not in paths:
        paths.append(sys.prefix)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(paths)
    return env


def node_executable(name: str, env: dict[str, str] | None = None) -> Path:
    """<prefix>/lib/dels3d_ros/<name>, the prefix found through the ament index."""
    env = env or ros_env()
    for prefix in env["AMENT_PREFIX_PATH"].split(os.pathsep):
        if (Path(prefix) / "share/ament_index/resource_index/packages" / PACKAGE).is_file():
            exe = Path(prefix) / "lib" / PACKAGE / name
            if os.access(exe, os.X_OK):
                return exe
            raise FileNotFoundError(f"{exe}: no such executable in package {PACKAGE} (run `make setup`)")
    raise FileNotFoundError(f"package {PACKAGE} is not in the ament index on AMENT_PREFIX_PATH "
                            f"({env['AMENT_PREFIX_PATH']}); run `make setup`")


def start_node(name: str, params: dict[str, object] | None = None, params_file: Path | None = None,
               env: dict[str, str] | None = None, **popen) -> subprocess.Popen:
    """Start a node executable as its own process with ROS parameters."""
    env = env or ros_env()
    cmd = [str(node_executable(name, env)), "--ros-args"]
    if params_file is not None:
        cmd += ["--params-file", str(params_file)]
    for key, value in (params or {}).items():
        cmd += ["-p", f"{key}:={value}"]
    return subprocess.Popen(cmd, env=env, **popen)


def stop(proc: subprocess.Popen, timeout_s: float = 10.0) -> int:
    """SIGINT, then SIGKILL if it does not exit in time; returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(2)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode
