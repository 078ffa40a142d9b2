"""dels3d stack: the graph from a configuration file, as processes and in one process."""

import signal
import subprocess
import sys
import threading
import time

import pytest
import rclpy
import yaml
from node_process import PosePlayer, alive, wait_until
from rclpy.executors import SingleThreadedExecutor

from dels3d_ros.core.datasets.format import Dataset

pytestmark = pytest.mark.graph

DELS3D = [sys.executable, "-m", "dels3d_ros.cli"]


def stack_file(tmp_path, map_path, **renderer):
    path = tmp_path / "stack.yaml"
    path.write_text(yaml.safe_dump({"nodes": [
        {"name": "map_server", "params": "params/map_server.yaml", "parameters": {"map_path": str(map_path)}},
        {"name": "renderer", "params": "params/renderer.yaml", "parameters": renderer}]}))
    return path


def start_stack(args, **popen):
    """`dels3d stack ARGS` with SIGINT ignored, as a script's `dels3d stack &` starts it; (process, its lines)."""
    proc = subprocess.Popen([*DELS3D, "stack", *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN), **popen)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True).start()
    return proc, lines


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL], ids=lambda s: s.name)
def test_a_signal_to_the_stack_alone_ends_every_node_it_started(tiny_dataset, tmp_path, sig):
    import psutil

    proc, lines = start_stack(["--params", str(stack_file(tmp_path, tiny_dataset / "map"))])
    try:
        assert wait_until(lambda: any(x.startswith("[stack] active: ") for x in lines), 60), "".join(lines)
        children = psutil.Process(proc.pid).children(recursive=True)
        assert len(alive(children)) == 2
        proc.send_signal(sig)          # the stack's process only, not its group
        assert wait_until(lambda: not alive(children), 10), [c.cmdline() for c in alive(children)]
        assert proc.wait(10) == (-signal.SIGKILL if sig == signal.SIGKILL else 0), "".join(lines)
    finally:
        proc.kill()
    if sig != signal.SIGKILL:
        out = "".join(lines)
        assert "[map_server] " in out and "serving" in out
        # the lifecycle nodes were shut down, then each stopped on the first signal, all within 5 s
        stopped = next(x for x in lines if x.startswith("[stack] stopped in "))
        assert float(stopped.split()[3]) <= 5.0, stopped
        assert stopped.count("exit 0 after SIGINT") == 2 and "lifecycle shutdown" not in out, out


def test_a_node_that_fails_to_configure_is_named_with_its_reason_and_nothing_is_left_running(tmp_path):
    import psutil

    proc = subprocess.Popen([*DELS3D, "stack", "--params", str(stack_file(tmp_path, tmp_path / "no-map")),
                             "--duration", "30"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    children = []
    while proc.poll() is None and not children:     # the node processes, to check they are gone after
        children = psutil.Process(proc.pid).children(recursive=True)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 1, out
    line = next((x for x in out.splitlines() if x.startswith("[stack] map_server failed to configure: ")), "")
    assert "no-map" in line and "does not exist" in line, out
    assert not any(c.is_running() and c.status() != psutil.STATUS_ZOMBIE for c in children)


def test_with_restart_a_killed_node_is_started_again_and_a_failing_one_backs_off(tiny_dataset, tmp_path):
    import psutil

    path = tmp_path / "stack.yaml"
    path.write_text(yaml.safe_dump({"restart": True, "nodes": [
        {"name": "map_server", "params": "params/map_server.yaml",
         "parameters": {"map_path": str(tiny_dataset / "map")}},
        {"name": "recorder", "params": "params/recorder.yaml",
         "parameters": {"output": str(tmp_path / "exists"), "topics": ["/x"]}}]}))
    (tmp_path / "exists").mkdir()                       # the recorder cannot start: its output exists
    # 20 s: on a machine 1.7x slower than usual, each failing start of the recorder took seconds and a 10 s
    # stack had restarted it only twice
    proc = subprocess.Popen([*DELS3D, "stack", "--params", str(path), "--duration", "20"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    try:
        # kill map_server once the stack has brought it up (a fixed delay raced its start on a slow machine; its
        # 'serving' line comes at configure, before the stack activates it)
        deadline = time.monotonic() + 30
        while not any(line.startswith("[stack] active: ") for line in lines):    # brought up, not only loaded
            assert time.monotonic() < deadline and proc.poll() is None, "".join(lines)
            time.sleep(0.1)
        def is_server(c):
            try:
                return any("map_server" in a for a in c.cmdline())
            except psutil.Error:       # a recorder that has just died (a zombie) or gone
                return False
        server = [c for c in psutil.Process(proc.pid).children(recursive=True) if is_server(c)]
        server[0].kill()
        proc.wait(timeout=60)
        reader.join(timeout=10)        # it ends at the end of the output
        out = "".join(lines)
    finally:
        proc.kill()
    assert proc.returncode == 0, out
    assert out.count("serving") == 2 and "[stack] restarting map_server in 1 s" in out
    # the recorder fails at once every time: 1, 2, 4 s apart, not every 0.2 s
    delays = [line.split(" in ")[1].split(" s")[0] for line in out.splitlines()
              if line.startswith("[stack] restarting recorder")]
    assert delays[:3] == ["1", "2", "4"] and len(delays) <= 6, out
    # at the end the recorder is between two tries, or caught in one: failing its start again, or stopped by the
    # SIGINT before it looked at its output (CI caught that: exit 0). Each is said, and none makes the stack's
    # status an error (restart: true expects the deaths)
    stopped = next(line for line in out.splitlines() if line.startswith("[stack] stopped in "))
    recorder = stopped.split("recorder ", 1)[1].split(", ")[0]
    assert "(had died; restart" in recorder or recorder == "exit 0 after SIGINT", stopped


def test_single_process_stack_renders_label_maps(tiny_dataset, tmp_path):
    proc, lines = start_stack(["--single-process", "--duration", "60", "--params",
                               str(stack_file(tmp_path, tiny_dataset / "map", tile_radius=60.0))])
    rclpy.init()
    node = PosePlayer()
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    try:
        ds = Dataset.load(tiny_dataset)
        r = ds.rounds["round_02"]
        deadline = time.monotonic() + 40
        ok = False
        while time.monotonic() < deadline and not ok:
            node.send(ds, r.poses[4], r.stamps_ns[4])
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                ex.spin_once(timeout_sec=0.05)
            m = node.out.get(r.stamps_ns[4])
            ok = m is not None and m.coverage > 0.05
        assert ok, "no label map with map points from the single-process stack"
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown()
        proc.send_signal(signal.SIGTERM)           # as systemd or `timeout` stops it
        code = proc.wait(30)
    assert code == 0, "".join(lines)
