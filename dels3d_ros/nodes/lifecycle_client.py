"""The manager's side of the ROS 2 lifecycle: other processes' nodes driven through their change_state
services, as nav2's lifecycle_manager does. Its own rclpy context, so a process with nodes of its own (a
player, a test) can use it beside them."""

from __future__ import annotations

import time
from collections.abc import Callable

import rclpy
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

CONFIGURE, ACTIVATE = Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE
DEACTIVATE, SHUTDOWN = Transition.TRANSITION_DEACTIVATE, Transition.TRANSITION_INACTIVE_SHUTDOWN


class TransitionFailed(RuntimeError):
    """A node refused a transition, died, or did not answer; `node` names it."""

    def __init__(self, node: str, message: str) -> None:
        super().__init__(message)
        self.node = node


class LifecycleClient:
    def __init__(self, name: str = "dels3d_stack") -> None:
        self.context = rclpy.Context()
        # no rclpy signal handlers: SIGINT and SIGTERM stay the manager's (dels3d stack stops its children then)
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def change(self, names: list[str], transition: int, timeout_s: float,
               alive: Callable[[str], bool] = lambda name: True) -> None:
        """The transition asked of every named node at once; returns when all succeeded, else TransitionFailed
        names the first that refused, died (alive(name) false) or did not answer within timeout_s."""
        deadline = time.monotonic() + timeout_s
        clients = {n: self.node.create_client(ChangeState, f"/{n}/change_state") for n in names}
        futures: dict[str, object] = {}
        try:
            while len(futures) < len(names) or not all(f.done() for f in futures.values()):
                for n, client in clients.items():
                    if n not in futures and client.service_is_ready():
                        futures[n] = client.call_async(ChangeState.Request(transition=Transition(id=transition)))
                for n in names:
                    if not alive(n):
                        raise TransitionFailed(n, f"{n} exited")
                    if n in futures and futures[n].done() and not futures[n].result().success:
                        raise TransitionFailed(n, f"{n} refused the transition")
                if time.monotonic() > deadline:
                    late = [n for n in names if n not in futures or not futures[n].done()]
                    raise TransitionFailed(late[0], f"{late[0]} did not answer within {timeout_s:g} s")
                self.executor.spin_once(timeout_sec=0.05)
            failed = [n for n in names if not futures[n].result().success]
            if failed:
                raise TransitionFailed(failed[0], f"{failed[0]} refused the transition")
        finally:
            for client in clients.values():
                self.node.destroy_client(client)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
