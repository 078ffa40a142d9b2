"""The last-resort guard: an exception escaping a node's callback is counted in /diagnostics, not fatal."""

import subprocess
import sys
import time

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray

pytestmark = pytest.mark.graph

FAULTY_NODE = '''
import sys
from dels3d_ros.nodes.diagnostics import Diagnostics
from dels3d_ros.nodes.runner import GuardedNode, run_node

class Faulty(GuardedNode):
    def __init__(self):
        super().__init__("faulty")
        self.diag = Diagnostics(self, period_s=0.3)
        self.ticks = 0
        self.create_timer(0.1, self.tick)

    def tick(self):
        self.ticks += 1
        self.diag.group("work").values["ticks"] = self.ticks
        if self.ticks in (3, 4):
            raise ZeroDivisionError("planted bug")

sys.exit(run_node(Faulty))
'''


def test_an_exception_in_a_callback_is_counted_as_an_internal_error_and_the_node_keeps_running():
    proc = subprocess.Popen([sys.executable, "-c", FAULTY_NODE], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    rclpy.init()
    node = rclpy.create_node("guard_watcher")
    status: dict[str, dict[str, str]] = {}
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: status.update({s.name: {kv.key: kv.value for kv in s.values}
                                                      for s in m.status}), 10)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and int(status.get("faulty: work", {}).get("ticks", 0)) < 15:
            rclpy.spin_once(node, timeout_sec=0.1)
        assert proc.poll() is None, proc.communicate()[0]
        assert int(status["faulty: work"]["ticks"]) >= 15, status          # it kept ticking after the errors
        internal = status["faulty: internal"]
        assert internal["internal_errors"] == "2" and "ZeroDivisionError: planted bug" in internal["last_error"]
    finally:
        node.destroy_node()
        rclpy.shutdown()
        proc.terminate()
        out = proc.communicate(timeout=30)[0]
    assert "internal error (the node keeps running)" in out


STOPPED_WHILE_STARTING = '''
import sys
import rclpy
from dels3d_ros.nodes.runner import run_node

def factory():
    rclpy.try_shutdown()         # what rclpy's SIGINT handler does while a node is being built
    raise RuntimeError("Failed to create publisher: rcl node's context is invalid")

sys.exit(run_node(factory))
'''


def test_a_stop_while_a_node_is_being_built_exits_cleanly_without_a_traceback():
    res = subprocess.run([sys.executable, "-c", STOPPED_WHILE_STARTING], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
    crash = subprocess.run([sys.executable, "-c", STOPPED_WHILE_STARTING.replace("rclpy.try_shutdown()", "pass")],
                           capture_output=True, text=True, timeout=60)
    assert crash.returncode != 0 and "context is invalid" in crash.stderr     # a real failure still says so


STOPPED_WHILE_CONFIGURING = '''
import sys
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from dels3d_ros.nodes.managed import ManagedNode
from dels3d_ros.nodes.runner import run_node

class Slow(ManagedNode):
    def __init__(self):
        super().__init__("slow")

    def configure(self):
        rclpy.try_shutdown()         # Ctrl-C while the map loads: rclpy's handler invalidates the context
        self.create_publisher(DiagnosticArray, "/diagnostics", 10)

sys.exit(run_node(Slow))
'''


def test_a_stop_while_a_lifecycle_node_configures_exits_cleanly_without_a_configure_error():
    res = subprocess.run([sys.executable, "-c", STOPPED_WHILE_CONFIGURING], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0 and "Traceback" not in res.stderr and "configure failed" not in res.stderr, res.stderr
    crash = subprocess.run([sys.executable, "-c", STOPPED_WHILE_CONFIGURING.replace("rclpy.try_shutdown()",
                                                                                    "raise ValueError('bad map')")],
                           capture_output=True, text=True, timeout=60)
    assert crash.returncode == 2 and "configure failed" in crash.stderr and "bad map" in crash.stderr
