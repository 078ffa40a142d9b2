"""`dels3d stack`: bring up the node graph from a configuration file, as separate processes (logs
prefixed by node name) or in one process on a multi-threaded executor (`--single-process`)."""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from pathlib import Path

import yaml

from ..launch.processes import StopTimeouts
from ..launch.stack import (
    BringUpError,
    ProcessStack,
    StackConfig,
    merged_params_file,
    node_class,
    with_overrides,
    with_weights,
)


def add_parser(sub) -> None:
    p = sub.add_parser("stack", help="bring up the node graph (processes, or one process)",
                       description="Start the nodes listed in a stack file, each with its params file. Logs are "
                                   "prefixed by node name; Ctrl-C stops everything cleanly; a node that dies stops "
                                   "the stack with a non-zero exit (or is restarted, with restart: true).")
    p.add_argument("--params", type=Path, default=None,
                   help="stack file (default: the package's params/stack.yaml, wherever this runs from)")
    p.add_argument("--weights", type=Path, default=None,
                   help="a weights folder (`dels3d train chain --out`) every network loads from, each file named as "
                        "the stack file names it, or as the package does (default: the stack file's)")
    p.add_argument("overrides", nargs="*", metavar="NODE.PARAM:=VALUE",
                   help="a parameter for this run, over the stack file's (the value read as YAML, as ros2 launch "
                        "reads key:=value), e.g. pose_cnn.image_transport:=compressed")
    p.add_argument("--single-process", action="store_true", help="all nodes in this process, multi-threaded")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: run until Ctrl-C)")
    p.add_argument("--sigterm-timeout", type=float, default=StopTimeouts.sigterm_s,
                   help="on stop, seconds a node has after SIGINT before it gets SIGTERM (default %(default)s)")
    p.add_argument("--sigkill-timeout", type=float, default=StopTimeouts.sigkill_s,
                   help="and after SIGTERM before SIGKILL (default %(default)s)")
    p.set_defaults(func=cmd_stack)


def run_single_process(config: StackConfig, folder: Path, duration: float) -> int:
    """All nodes in this process: a multi-threaded executor, except for nodes that own an OpenGL context
    (an EGL context is current on one thread only), which spin on this, their creating, thread."""
    import rclpy
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

    from ..nodes.runner import StartupError, ros_process

    args = ["--ros-args"]
    for spec in config.nodes:
        args += ["--params-file", str(merged_params_file(spec, folder))]
    with ros_process(args) as nodes:
        pool, gl_thread = MultiThreadedExecutor(), SingleThreadedExecutor()
        try:
            for spec in config.nodes:
                try:
                    nodes.append(node_class(spec.name)())
                    if hasattr(nodes[-1], "bring_up"):     # in the stack file's order
                        nodes[-1].bring_up()
                except StartupError as e:
                    print(f"error: {e}", file=sys.stderr)
                    return 2
                (gl_thread if getattr(nodes[-1], "owns_gl_context", False) else pool).add_node(nodes[-1])
            threading.Thread(target=pool.spin, daemon=True).start()
            deadline = time.monotonic() + duration if duration > 0 else None
            while rclpy.ok() and (deadline is None or time.monotonic() < deadline):
                gl_thread.spin_once(timeout_sec=0.1)
        finally:
            pool.shutdown()
            gl_thread.shutdown()
    return 0


def cmd_stack(args: argparse.Namespace) -> int:
    try:
        config = StackConfig.load(args.params)
        if args.weights is not None:
            config = with_weights(config, args.weights)
        config = with_overrides(config, args.overrides)
    except (OSError, ValueError, yaml.YAMLError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="dels3d-stack-") as tmp:
        if args.single_process:
            return run_single_process(config, Path(tmp), args.duration)
        try:
            stack = ProcessStack(config, Path(tmp), timeouts=StopTimeouts(args.sigterm_timeout, args.sigkill_timeout))
        except FileNotFoundError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        except BringUpError as e:
            print(f"[stack] {e}", flush=True)
            return 1
        code = 0
        try:
            code = stack.watch(args.duration)
        except KeyboardInterrupt:          # Ctrl-C, SIGINT or SIGTERM (cli/main.py)
            pass
        finally:
            stack.stop()
        # 1: a node died, or one had to be made to stop (SIGTERM, SIGKILL) or exited with an error
        return code or (0 if stack.stopped_cleanly else 1)
