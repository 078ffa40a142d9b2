"""A node executable started as its own process, its merged output collected by a thread."""

import signal
import subprocess
import sys
import threading
import time

import pytest
from dels3d_msgs.msg import LabelMap
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo

from dels3d_ros.core.noise import GpsImuNoise
from dels3d_ros.launch.processes import start_node
from dels3d_ros.nodes import conversions as conv

GPS_IMU_COVARIANCE = GpsImuNoise().covariance().ravel().tolist()
# a frame node's parameters for a test that counts every frame: none skipped, however late, none replaced
EVERY_FRAME = {"max_age_s": 0.0, "newest_first": False}


def spin_until(ex, cond, timeout):
    """Spin the executor until cond() holds or timeout seconds pass; cond()'s last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not cond():
        ex.spin_once(timeout_sec=0.05)
    return cond()


def spin_while_coming(ex, cond, progress, quiet_s: float, limit_s: float = 120.0):
    """Spin until cond() holds, for as long as progress() keeps changing within quiet_s (a loaded machine is
    slow, which is not a failure; silence is); cond()'s last value."""
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline and not cond():
        seen = progress()
        if not spin_until(ex, lambda seen=seen: cond() or progress() != seen, quiet_s):
            break                     # nothing came for quiet_s
    return cond()


def wait_until(cond, timeout):
    """Poll cond() until it holds or timeout seconds pass; cond()'s last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not cond():
        time.sleep(0.05)
    return cond()


def run_cli(args: list[str], timeout: float, **popen) -> subprocess.CompletedProcess:
    """`dels3d ARGS` to its end, output captured. Past timeout it gets SIGINT (it stops what it started and
    prints what it has) and the test fails with its last output: where it hung, not only that it did."""
    proc = subprocess.Popen([sys.executable, "-m", "dels3d_ros.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **popen)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)
        try:
            out, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        pytest.fail(f"dels3d {' '.join(args)} ran past {timeout:g} s; its last output:\n{out[-8000:]}\n{err[-4000:]}")
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def alive(procs: list) -> list:
    """The psutil processes that still run (a zombie has ended)."""
    import psutil

    def running(p) -> bool:
        try:
            return p.is_running() and p.status() != psutil.STATUS_ZOMBIE
        except psutil.Error:
            return False
    return [p for p in procs if running(p)]


class NodeProcess:
    def __init__(self, name: str, params: dict, params_file=None):
        self.p = start_node(name, params, params_file, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        threading.Thread(target=lambda: self.lines.extend(self.p.stdout), daemon=True).start()

    @property
    def output(self) -> str:
        return "".join(self.lines)

    def wait_for(self, text: str, timeout: float = 30.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.output:
                return True
            if self.p.poll() is not None:
                time.sleep(0.2)
                return text in self.output
            time.sleep(0.05)
        return False


class PosePlayer(Node):
    """Plays camera_info + GPS/IMU poses like a drive and collects the coarse label maps by stamp."""

    def __init__(self):
        super().__init__("test_drive")
        self.info_pub = self.create_publisher(CameraInfo, "/camera/camera_info", 10)
        self.pose_pub = self.create_publisher(PoseWithCovarianceStamped, "/gnss_imu/pose", 10)
        self.out: dict[int, LabelMap] = {}
        self.diag: list[DiagnosticArray] = []
        self.create_subscription(LabelMap, "/dels3d/render/coarse", self.on_map, 50)
        self.create_subscription(DiagnosticArray, "/diagnostics", self.diag.append, 10)

    def on_map(self, msg):
        self.out[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = msg

    def send(self, ds, pose, stamp_ns):
        """camera_info, and the GPS/IMU pose unless pose is None (an outage)."""
        sec, ns = divmod(stamp_ns, 10**9)
        hdr = conv.header(conv.Time(sec=sec, nanosec=ns), "camera_optical")
        self.info_pub.publish(conv.camera_to_msg(ds.camera, hdr))
        if pose is None:
            return
        m = PoseWithCovarianceStamped()
        m.header = conv.header(hdr.stamp, "map")
        m.pose.pose = pose if not hasattr(pose, "q") else conv.pose_to_msg(pose)
        m.pose.covariance = GPS_IMU_COVARIANCE      # the noise's, as a GNSS/INS driver says its own
        self.pose_pub.publish(m)
