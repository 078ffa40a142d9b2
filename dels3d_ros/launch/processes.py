"""Finding and starting node executables the way `ros2 run` does (ament index -> lib/<pkg>/<exe>)."""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

PACKAGE = "dels3d_ros"
# its executables whose node is a lifecycle node (nodes/managed.ManagedNode; a test checks the list)
LIFECYCLE_NODES = ("map_server", "renderer", "pose_cnn", "pose_gru", "segmenter")

# set for the processes dels3d starts (ros_env): they end when it does (end_with_parent)
PARENT_PID_ENV = "DELS3D_PARENT_PID"
PR_SET_PDEATHSIG = 1


def end_with_parent() -> None:
    """A process started by dels3d (stack, demo, bench...) gets SIGTERM when its parent dies, SIGKILLed or not,
    so no graph is left running behind a stack that is gone (Linux prctl; elsewhere nothing)."""
    parent = os.environ.get(PARENT_PID_ENV, "")
    if not parent.isdigit() or not sys.platform.startswith("linux"):
        return
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != int(parent):     # the parent died before the line above
        os.kill(os.getpid(), signal.SIGTERM)


def ros_env() -> dict[str, str]:
    """The environment for node processes: this prefix on the ament index path."""
    env = dict(os.environ)
    paths = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if sys.prefix not in paths:
        paths.append(sys.prefix)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(paths)
    env[PARENT_PID_ENV] = str(os.getpid())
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


@dataclass(frozen=True)
class StopTimeouts:
    """How long stop_all waits at each step (ros2 launch's sigterm_timeout and sigkill_timeout)."""

    sigterm_s: float = 5.0     # after SIGINT, before SIGTERM
    sigkill_s: float = 5.0     # after SIGTERM, before SIGKILL


def how_it_ended(returncode: int) -> str:
    """'exit 0', 'exit 2' or the signal that killed it ('SIGKILL')."""
    return f"exit {returncode}" if returncode >= 0 else signal.Signals(-returncode).name


def stop_all(procs: Mapping[str, subprocess.Popen], timeouts: StopTimeouts | None = None) -> dict[str, str]:
    """SIGINT to every process at once, SIGTERM to those still running after sigterm_s, SIGKILL after sigkill_s
    more, as ros2 launch does; returns when all are gone, how each ended ('exit 0 after SIGINT', 'SIGKILL')."""
    timeouts = timeouts or StopTimeouts()
    ended: dict[str, str] = {}
    sent = ""
    for sig, grace_s in ((signal.SIGINT, timeouts.sigterm_s), (signal.SIGTERM, timeouts.sigkill_s),
                         (signal.SIGKILL, None)):
        for name, proc in procs.items():
            if name not in ended and proc.poll() is not None:
                ended[name] = how_it_ended(proc.returncode) + (f" after {sent}" if sent else "")
        alive = [name for name in procs if name not in ended]
        if not alive:
            break
        for name in alive:
            procs[name].send_signal(sig)
        sent = sig.name
        deadline = None if grace_s is None else time.monotonic() + grace_s
        for name in alive:
            with contextlib.suppress(subprocess.TimeoutExpired):
                procs[name].wait(None if deadline is None else max(0.0, deadline - time.monotonic()))
    for name, proc in procs.items():
        ended.setdefault(name, how_it_ended(proc.wait()) + f" after {sent}")
    return ended


@contextlib.contextmanager
def held_signals():
    """SIGINT and SIGTERM ignored inside (the main thread's; elsewhere nothing): a second Ctrl-C must not cut a
    stop short and leave children behind."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = {sig: signal.signal(sig, signal.SIG_IGN) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)


def stop_on_signals() -> None:
    """SIGINT and SIGTERM raise KeyboardInterrupt in the main thread, so that a command's cleanup (stopping the
    processes it started) runs whichever it gets; SIGINT too when the shell started us with it ignored (`&`)."""
    def interrupt(signum, frame):
        raise KeyboardInterrupt(signal.Signals(signum).name)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, interrupt)


def stop(proc: subprocess.Popen, timeout_s: float = 10.0) -> int:
    """stop_all for one process, SIGTERM after timeout_s; returns its exit code."""
    stop_all({"process": proc}, StopTimeouts(sigterm_s=timeout_s))
    return proc.returncode
