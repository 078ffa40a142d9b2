"""Lifecycle (managed) nodes, as nav2's: __init__ declares the parameters, `configure` loads the map or the
weights, checks them and makes the node's publishers, subscriptions, services and timers, `activate` lets
inputs in. A node started alone (`autostart`, the default) goes through both itself; `dels3d stack` starts
its nodes with autostart false and drives the transitions over the lifecycle services."""

from __future__ import annotations

import functools
import traceback

from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import DurabilityPolicy

from .runner import GuardedNode, Param, StartupError, declare_params

# the Node property listing each kind of entity -> its destroy method
ENTITY_KINDS = {"publishers": "destroy_publisher", "subscriptions": "destroy_subscription",
                "services": "destroy_service", "timers": "destroy_timer", "clients": "destroy_client",
                "guards": "destroy_guard_condition"}


# what every lifecycle node declares besides its own PARAMS
MANAGED_PARAMS = (Param("autostart", True, "configure and activate at start; false: wait for a lifecycle manager "
                                           "(dels3d stack) to do it"),)


class ManagedNode(GuardedNode, LifecycleNode):
    """A GuardedNode with the ROS 2 lifecycle. Inputs that arrive while it is not active are ignored (latched
    ones excepted) and its services answer with their default response (success false); cleanup destroys what
    configure made and forgets what it loaded."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.autostart = bool(declare_params(self, MANAGED_PARAMS)["autostart"])
        self.active = False
        self.configure_error = ""
        self._made: tuple[list, set[str]] = ([], set())     # entities and attributes that configure made

    # --- what a node defines -------------------------------------------------------------------

    def configure(self) -> None:
        """Load, check, make publishers and subscriptions; StartupError says what is wrong."""
        raise NotImplementedError

    def activate(self) -> None:
        """Called as the node becomes active (e.g. to publish latched messages)."""

    def release(self) -> None:
        """Free what configure holds beyond ROS entities (threads, GL contexts)."""

    # --- the lifecycle -------------------------------------------------------------------------

    def bring_up(self) -> None:
        """configure and activate, as a manager would; StartupError if configure fails."""
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise StartupError(self.configure_error or f"{self.get_name()}: configure failed")
        self.trigger_activate()

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        before = ({kind: set(map(id, getattr(self, kind))) for kind in ENTITY_KINDS}, set(vars(self)))
        try:
            self.configure()
            ok = True
        except Exception as e:      # rclpy would turn it into ERROR without a word: say what went wrong
            ok = False
            if not self.context.ok():       # Ctrl-C during configure invalidated the context: a stop, not a fault
                self.configure_error = "stopped during configure"
            else:
                self.configure_error = (str(e) if isinstance(e, StartupError)
                                        else "".join(traceback.format_exception(e)))
                self.get_logger().error(f"configure failed: {self.configure_error}")
        made = [(kind, e) for kind in ENTITY_KINDS for e in getattr(self, kind) if id(e) not in before[0][kind]]
        self._made = (made, set(vars(self)) - before[1] - {"configure_error"})
        if not ok:
            self._forget()
            return TransitionCallbackReturn.FAILURE
        self.configure_error = ""
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.activate()
        self.active = True
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._forget()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        return TransitionCallbackReturn.SUCCESS

    def _forget(self) -> None:
        self.active = False
        entities, attributes = self._made
        if entities or attributes:
            self.release()
        for kind, entity in entities:
            getattr(self, ENTITY_KINDS[kind])(entity)
        for name in attributes:
            delattr(self, name)
        self._made = ([], set())

    def destroy_node(self) -> None:
        if self._made[0] or self._made[1]:
            self.release()
        super().destroy_node()

    # --- inputs only while active --------------------------------------------------------------

    def create_subscription(self, msg_type, topic, callback, qos_profile, *args, **kwargs):
        # a latched input is state (the map's info), sent once on matching: taken in any state
        if getattr(qos_profile, "durability", None) != DurabilityPolicy.TRANSIENT_LOCAL:
            callback = self._while_active(callback)
        return super().create_subscription(msg_type, topic, callback, qos_profile, *args, **kwargs)

    def _while_active(self, callback):
        @functools.wraps(callback)        # rclpy reads the callback's signature: (msg) or (msg, message_info)
        def call(*args):
            return callback(*args) if self.active else None
        return call

    def create_service(self, srv_type, srv_name, callback, *args, **kwargs):
        return super().create_service(
            srv_type, srv_name, lambda req, res: callback(req, res) if self.active else res, *args, **kwargs)
