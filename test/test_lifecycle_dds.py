"""Lifecycle nodes: a graph node started with autostart false waits for a manager and takes inputs only while
active; the transitions over its services, driven by the stack's LifecycleClient."""

import time
from importlib.metadata import entry_points

import pytest
import rclpy
from geometry_msgs.msg import PoseWithCovarianceStamped
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from node_process import NodeProcess, spin_until
from rclpy.executors import SingleThreadedExecutor
from rclpy.task import Future

from dels3d_ros.launch.lifecycle_client import LifecycleClient, TransitionFailed
from dels3d_ros.launch.processes import LIFECYCLE_NODES, stop
from dels3d_ros.launch.stack import node_class
from dels3d_ros.nodes import conversions as conv
from dels3d_ros.nodes.managed import ManagedNode

pytestmark = pytest.mark.graph


def test_the_graph_nodes_and_only_they_are_lifecycle_nodes():
    names = [e.name for e in entry_points(group="console_scripts") if e.value.startswith("dels3d_ros.nodes.")]
    assert {n for n in names if issubclass(node_class(n), ManagedNode)} == set(LIFECYCLE_NODES)


def test_a_node_without_autostart_waits_and_takes_inputs_only_while_active():
    rclpy.init()
    node = rclpy.create_node("lifecycle_test")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    got: list[int] = []
    node.create_subscription(PoseWithCovarianceStamped, "/dels3d/pose/refined",
                             lambda m: got.append(m.header.stamp.sec), 10)
    pub = node.create_publisher(PoseWithCovarianceStamped, "/dels3d/pose/cnn", 10)
    gru = NodeProcess("pose_gru", {"autostart": False})
    manager = LifecycleClient("lifecycle_test_manager")

    def send(sec: int) -> None:
        msg = PoseWithCovarianceStamped(header=conv.header(conv.Time(sec=sec), "map"))
        msg.pose.pose.orientation.w = 1.0
        pub.publish(msg)

    def answered(first: int) -> bool:
        """Poses sent until one is answered (the links match within seconds)."""
        for sec in range(first, first + 40):
            send(sec)
            if spin_until(ex, lambda: bool(got), 0.5):
                return True
        return False

    def change(transition: int) -> None:
        manager.change(["pose_gru"], transition, 60.0, alive=lambda n: gru.p.poll() is None)

    try:
        # unconfigured: its services answer, but it has no subscription yet and loaded nothing
        with pytest.raises(TransitionFailed, match="refused"):
            change(Transition.TRANSITION_ACTIVATE)          # activate before configure: not a valid transition
        assert pub.get_subscription_count() == 0 and "pose GRU from" not in gru.output
        change(Transition.TRANSITION_CONFIGURE)
        assert gru.wait_for("pose GRU from", 10) and spin_until(ex, lambda: pub.get_subscription_count() == 1, 10)
        for sec in range(5):                                 # inactive: matched, but no output
            send(sec)
        spin_until(ex, lambda: False, 1.5)
        assert got == []
        change(Transition.TRANSITION_ACTIVATE)
        assert answered(100), gru.output
        change(Transition.TRANSITION_DEACTIVATE)
        spin_until(ex, lambda: False, 0.5)
        got.clear()
        for sec in range(200, 205):
            send(sec)
        spin_until(ex, lambda: False, 1.5)
        assert got == []
        # cleanup forgets the weights and the subscription; configured again, it works again
        change(Transition.TRANSITION_CLEANUP)
        assert spin_until(ex, lambda: pub.get_subscription_count() == 0, 10)
        change(Transition.TRANSITION_CONFIGURE)
        change(Transition.TRANSITION_ACTIVATE)
        assert answered(300), gru.output
        assert gru.p.poll() is None and "Traceback" not in gru.output
    finally:
        manager.close()
        stop(gru.p)
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


class AnswersLost(LifecycleClient):
    """Every change_state answer lost, as rmw_fastrtps drops one whose client reader matched too late."""

    def _call(self, client, request):
        future = super()._call(client, request)
        return Future() if isinstance(request, ChangeState.Request) else future


def test_a_transition_whose_answer_is_lost_completes_once_the_node_says_its_state():
    gru = NodeProcess("pose_gru", {"autostart": False})
    manager, plain = AnswersLost("lifecycle_lost_answers"), LifecycleClient("lifecycle_answers_kept")

    def change(client: LifecycleClient, transition: int, timeout_s: float = 60.0) -> None:
        client.change(["pose_gru"], transition, timeout_s, alive=lambda n: gru.p.poll() is None)
    try:
        t0 = time.monotonic()
        change(manager, Transition.TRANSITION_CONFIGURE)
        change(manager, Transition.TRANSITION_ACTIVATE)
        assert time.monotonic() - t0 < 30, "the state polls came too late"
        assert "pose GRU from" in gru.output, gru.output
        change(plain, Transition.TRANSITION_DEACTIVATE)          # refused unless it is active
        with pytest.raises(TransitionFailed, match="did not answer within 3 s"):   # refused, the answer lost:
            change(manager, Transition.TRANSITION_ACTIVE_SHUTDOWN, 3.0)           # its state is not the goal
        assert gru.p.poll() is None
    finally:
        manager.close()
        plain.close()
        stop(gru.p)
