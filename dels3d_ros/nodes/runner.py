"""The `main` of every node executable: init, spin, clean exit on Ctrl-C or shutdown."""

from __future__ import annotations

import contextlib
import functools
import sys
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from ..launch.processes import end_with_parent
from .dds import use_project_profile


@dataclass(frozen=True)
class Param:
    """A node parameter, written once: its name, default, description and (for numbers) inclusive range."""

    name: str
    default: object
    description: str
    range: tuple[float, float] | None = None

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(description=self.description)
        if self.range is not None and isinstance(self.default, int) and not isinstance(self.default, bool):
            d.integer_range = [IntegerRange(from_value=int(self.range[0]), to_value=int(self.range[1]), step=1)]
        elif self.range is not None:
            d.floating_point_range = [FloatingPointRange(from_value=float(self.range[0]),
                                                         to_value=float(self.range[1]), step=0.0)]
        return d


def declare_params(node: Node, params: Sequence[Param]) -> dict[str, object]:
    """Declare every parameter with its description and range; their values (StartupError names one out of range)."""
    values = {}
    for p in params:
        try:
            values[p.name] = node.declare_parameter(p.name, p.default, p.descriptor()).value
        except InvalidParameterValueException as e:
            allowed = f" (allowed: {p.range[0]}..{p.range[1]})" if p.range else ""
            raise StartupError(f"parameter {p.name}: {e}{allowed}") from None
    return values


class StartupError(Exception):
    """A node cannot start (bad parameter, unusable input file); the message says why."""


def report_internal_error(node: Node, error: Exception) -> None:
    """The last resort for an exception that escaped a callback: counted in /diagnostics, logged, not fatal."""
    diag = getattr(node, "diag", None)
    if diag is not None:
        group = diag.group("internal")
        group.count("internal_errors")
        group.error(f"{type(error).__name__}: {error}")
    node.get_logger().error(f"internal error (the node keeps running): "
                            f"{''.join(traceback.format_exception(error)).rstrip()}", throttle_duration_sec=5.0)


class GuardedNode(Node):
    """A Node whose subscription, timer and service callbacks cannot end the process: an exception that
    escapes one (a bug, or an input no check foresaw) is counted in the node's /diagnostics group
    `internal` and logged, the message is dropped, and the node keeps spinning."""

    def create_subscription(self, msg_type, topic, callback, *args, **kwargs):
        return super().create_subscription(msg_type, topic, self._guarded(callback), *args, **kwargs)

    def create_timer(self, timer_period_sec, callback, *args, **kwargs):
        return super().create_timer(timer_period_sec, self._guarded(callback), *args, **kwargs)

    def create_service(self, srv_type, srv_name, callback, *args, **kwargs):
        def serve(request, response):
            try:
                return callback(request, response)
            except Exception as e:
                report_internal_error(self, e)
                return response      # the caller gets the default answer (success false)
        return super().create_service(srv_type, srv_name, serve, *args, **kwargs)

    def _guarded(self, fn: Callable) -> Callable:
        @functools.wraps(fn)        # rclpy reads the callback's signature: (msg) or (msg, message_info)
        def call(*args):
            try:
                return fn(*args)
            except Exception as e:
                report_internal_error(self, e)
        return call


def spin_guarded(executor: Executor, node: Node) -> None:
    """executor.spin_once until shutdown; an exception the node's own guards did not catch (a future's done
    callback, say) is reported to the node instead of ending the process."""
    while rclpy.ok():
        try:
            executor.spin_once(timeout_sec=1.0)     # a shutdown wakes it at once: the timeout only bounds idling
        except (KeyboardInterrupt, ExternalShutdownException):
            raise
        except Exception as e:
            if not rclpy.ok():      # the context went down during spin_once (SIGINT): that is the shutdown
                break
            report_internal_error(node, e)


@contextlib.contextmanager
def ros_process(args: list[str] | None = None) -> Iterator[list[Node]]:
    """rclpy for this process: the nodes put in the yielded list are destroyed and rclpy shut down at the end,
    and a stop (Ctrl-C, SIGTERM, a shutdown while a node is built or spun) ends it quietly. The one shutdown
    path of a node executable and of `dels3d stack --single-process`."""
    use_project_profile()
    end_with_parent()
    rclpy.init(args=args)
    nodes: list[Node] = []
    try:
        yield nodes
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
        # Ctrl-C or SIGTERM while a node was being built or spun: rclpy's handler invalidated the context under
        # it (RCLError "context is invalid"); that is a stop, not a crash
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Spin the node the factory builds (or call its run() when it has one, e.g. a player);
    returns the process exit code (2 when it cannot start)."""
    code = 0
    with ros_process(args) as nodes:
        try:
            nodes.append(factory())
            if getattr(nodes[0], "autostart", False):      # a lifecycle node without a manager
                nodes[0].bring_up()
        except StartupError as e:
            if not rclpy.ok():      # stopped while starting: ros_process ends it quietly, as any stop
                raise
            print(f"error: {e}", file=sys.stderr)
            return 2
        node = nodes[0]
        if hasattr(node, "run"):
            code = node.run()
        else:
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            spin_guarded(executor, node)
    return code
