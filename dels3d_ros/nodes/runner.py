"""The `main` of every node executable: init, spin, clean exit on Ctrl-C or shutdown."""

from __future__ import annotations

import sys
from collections.abc import Callable

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from .dds import use_project_profile


def declare(node: Node, name: str, default, description: str):
    """Declare a parameter with its description (so `ros2 param describe` explains it); its value."""
    return node.declare_parameter(name, default, ParameterDescriptor(description=description)).value


class StartupError(Exception):
    """A node cannot start (bad parameter, unusable input file); the message says why."""


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Spin the node the factory builds (or call its run() when it has one, e.g. a player);
    returns the process exit code (2 when it cannot start)."""
    use_project_profile()
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = factory()
        if hasattr(node, "run"):
            code = node.run()
        else:
            rclpy.spin(node)
    except StartupError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code
