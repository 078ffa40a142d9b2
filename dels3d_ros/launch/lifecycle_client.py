"""The manager's side of the ROS 2 lifecycle: other processes' nodes driven through their change_state
services, as nav2's lifecycle_manager does. Its own rclpy context, so a process with nodes of its own (a
player, a test) can use it beside them."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import rclpy
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.client import Client
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

CONFIGURE, ACTIVATE = Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE
DEACTIVATE, SHUTDOWN = Transition.TRANSITION_DEACTIVATE, Transition.TRANSITION_INACTIVE_SHUTDOWN


# the state each transition ends in (lifecycle_msgs/Transition -> lifecycle_msgs/State)
GOAL_STATE = {Transition.TRANSITION_CONFIGURE: State.PRIMARY_STATE_INACTIVE,
              Transition.TRANSITION_CLEANUP: State.PRIMARY_STATE_UNCONFIGURED,
              Transition.TRANSITION_ACTIVATE: State.PRIMARY_STATE_ACTIVE,
              Transition.TRANSITION_DEACTIVATE: State.PRIMARY_STATE_INACTIVE,
              Transition.TRANSITION_UNCONFIGURED_SHUTDOWN: State.PRIMARY_STATE_FINALIZED,
              Transition.TRANSITION_INACTIVE_SHUTDOWN: State.PRIMARY_STATE_FINALIZED,
              Transition.TRANSITION_ACTIVE_SHUTDOWN: State.PRIMARY_STATE_FINALIZED}
# rmw_fastrtps drops a service's answer when the client's reader has not matched within 100 ms (a loaded
# machine): a change_state not answered after this long is followed by get_state, asked again each period
ANSWER_WAIT_S = 2.0


class TransitionFailed(RuntimeError):
    """A node refused a transition, died, or did not answer; `node` names it."""

    def __init__(self, node: str, message: str) -> None:
        super().__init__(message)
        self.node = node


@dataclass
class _Asked:
    """One node's transition in flight: its change_state call and the get_state calls behind it."""

    change: Client
    state: Client
    goal: int
    answer: Future | None = None
    state_answer: Future | None = None
    asked_s: float = 0.0

    def outcome(self) -> bool | None:
        """True once done (answered, or the node says it is in the goal state), False if refused, else None."""
        if self.answer is not None and self.answer.done():
            return self.answer.result().success
        if self.state_answer is not None and self.state_answer.done():
            return True if self.state_answer.result().current_state.id == self.goal else None
        return None


class LifecycleClient:
    def __init__(self, name: str = "dels3d_stack") -> None:
        self.context = rclpy.Context()
        # no rclpy signal handlers: SIGINT and SIGTERM stay the manager's (dels3d stack stops its children then)
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _call(self, client: Client, request) -> Future:
        return client.call_async(request)

    def change(self, names: list[str], transition: int, timeout_s: float,
               alive: Callable[[str], bool] = lambda name: True) -> None:
        """The transition asked of every named node at once; returns when all succeeded, else TransitionFailed
        names the first that refused, died (alive(name) false) or did not answer within timeout_s."""
        deadline = time.monotonic() + timeout_s
        asked = {n: _Asked(self.node.create_client(ChangeState, f"/{n}/change_state"),
                           self.node.create_client(GetState, f"/{n}/get_state"), GOAL_STATE[transition])
                 for n in names}
        try:
            while not all(a.outcome() for a in asked.values()):
                now = time.monotonic()
                for n, a in asked.items():
                    if a.answer is None and a.change.service_is_ready():
                        a.answer = self._call(a.change, ChangeState.Request(transition=Transition(id=transition)))
                        a.asked_s = now
                    elif a.answer is not None and now - a.asked_s > ANSWER_WAIT_S and a.state.service_is_ready():
                        a.state_answer, a.asked_s = self._call(a.state, GetState.Request()), now
                    if not alive(n):
                        raise TransitionFailed(n, f"{n} exited")
                    if a.outcome() is False:
                        raise TransitionFailed(n, f"{n} refused the transition")
                if now > deadline:
                    late = next(n for n, a in asked.items() if not a.outcome())
                    raise TransitionFailed(late, f"{late} did not answer within {timeout_s:g} s")
                self.executor.spin_once(timeout_sec=0.05)
        finally:
            for a in asked.values():
                self.node.destroy_client(a.change)
                self.node.destroy_client(a.state)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
