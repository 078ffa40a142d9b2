"""Writes the docs' reference pages from the code: every node's parameters (its Param table), every `dels3d`
command's --help and, with --topics DATASET, the topics and services of the default stack as the running graph
shows them. `--check` writes nothing and fails, naming the page, when a page no longer matches the code."""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
from importlib.metadata import entry_points
from pathlib import Path

REFERENCE = Path(__file__).resolve().parent / "reference"
HELP_WIDTH = "100"        # argparse wraps --help to $COLUMNS: one width, whatever terminal generates the page


def node_modules() -> dict[str, str]:
    """The installed node executables (`ros2 run dels3d_ros NAME`) -> their modules, in setup.py's order."""
    scripts = entry_points(group="console_scripts")
    return {e.name: e.value.split(":")[0] for e in scripts if e.value.startswith("dels3d_ros.nodes.")}


def _cell(value: object) -> str:
    return str(value).replace("|", "\\|").replace("\n", " ")


def _default(value: object) -> str:
    """As a params file writes it."""
    return f"`{json.dumps(list(value) if isinstance(value, tuple) else value)}`"


def _kind(value: object) -> str:
    kinds = {bool: "bool", int: "int", float: "double", str: "string"}
    if isinstance(value, (list, tuple)):
        return f"{kinds.get(type(value[0]), 'string') if value else 'string'}[]"
    return kinds[type(value)]


def parameters_page() -> str:
    """Markdown: one table per node of its parameters (name, type, default, range, description)."""
    from dels3d_ros.launch.processes import LIFECYCLE_NODES
    from dels3d_ros.nodes.managed import MANAGED_PARAMS

    lines = ["# Node parameters", "",
             "Every parameter each node declares, from its `PARAMS` table (`dels3d_ros/nodes/`), as "
             "`ros2 param describe` gives it. The `params/*.yaml` files hold the values `dels3d stack` starts "
             "them with; a value outside its range is refused at start, naming the parameter.", ""]
    for name, module_name in node_modules().items():
        module = importlib.import_module(module_name)
        params = [*getattr(module, "PARAMS", ()), *(MANAGED_PARAMS if name in LIFECYCLE_NODES else ())]
        summary = (module.__doc__ or "").strip().split("\n\n")[0].replace("\n", " ")
        lines += [f"## {name}", "", summary, "", f"`ros2 run dels3d_ros {name}`"
                  + (" (a lifecycle node)" if name in LIFECYCLE_NODES else ""), ""]
        if not params:
            lines += ["No parameters.", ""]
            continue
        lines += ["| Parameter | Type | Default | Range | Description |", "|---|---|---|---|---|"]
        for p in params:
            bounds = f"{p.range[0]:g} .. {p.range[1]:g}" if p.range else ""
            lines.append(f"| `{p.name}` | {_kind(p.default)} | {_cell(_default(p.default))} | {bounds} | "
                         f"{_cell(p.description)} |")
        lines.append("")
    return "\n".join(lines)


def _commands(parser: argparse.ArgumentParser, prog: str):
    """(the command's words, its parser) for the parser and each subcommand under it, depth first."""
    yield prog, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for word, sub in action.choices.items():
                yield from _commands(sub, f"{prog} {word}")


def cli_page() -> str:
    """Markdown: every `dels3d` command's --help."""
    from dels3d_ros.cli.main import build_parser

    lines = ["# The dels3d command", "",
             "Every subcommand's `--help`, as `dels3d ... --help` prints it.", ""]
    columns = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = HELP_WIDTH
    try:
        for prog, parser in _commands(build_parser(), "dels3d"):
            lines += [f"{'#' * (prog.count(' ') + 2)} {prog}", "", "```text", parser.format_help().rstrip(), "```",
                      ""]
    finally:                       # the caller's width back (the suite calls this in its own process)
        if columns is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = columns
    return "\n".join(lines)


# what every node has (rclpy's parameter services, lifecycle services, /rosout): said once on the page
STANDARD = ("/rosout", "/parameter_events")
STANDARD_SERVICE_ENDINGS = ("/describe_parameters", "/get_parameter_types", "/get_parameters", "/list_parameters",
                            "/set_parameters", "/set_parameters_atomically", "/get_type_description",
                            "/change_state", "/get_available_states", "/get_available_transitions",
                            "/get_state", "/get_transition_graph")


def _qos(infos, node: str) -> str:
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    for info in infos:
        if info.node_name == node:
            q = info.qos_profile
            return (f"{'reliable' if q.reliability == ReliabilityPolicy.RELIABLE else 'best effort'}"
                    f"{', transient local' if q.durability == DurabilityPolicy.TRANSIENT_LOCAL else ''}")
    return ""


def graph_table(graph, names: list[str]) -> list[str]:
    """Markdown: for each node of `names` on `graph` (an rclpy node), its publishers, subscriptions and services
    with their types and QoS."""
    lines = []
    for name in names:
        rows = []
        for direction, listed, infos in (
                ("publishes", graph.get_publisher_names_and_types_by_node(name, "/"),
                 graph.get_publishers_info_by_topic),
                ("subscribes", graph.get_subscriber_names_and_types_by_node(name, "/"),
                 graph.get_subscriptions_info_by_topic)):
            for topic, types in sorted(listed):
                if topic not in STANDARD:
                    rows.append(f"| {direction} | `{topic}` | `{', '.join(types)}` | {_qos(infos(topic), name)} |")
        for service, types in sorted(graph.get_service_names_and_types_by_node(name, "/")):
            if not service.endswith(STANDARD_SERVICE_ENDINGS):
                rows.append(f"| serves | `{service}` | `{', '.join(types)}` | |")
        lines += [f"## {name}", "", "| | Name | Type | QoS |", "|---|---|---|---|", *rows, ""]
    return lines


def topics_page(dataset: Path | None) -> str:
    """Markdown: the default stack's topics and services, read off the running graph (on `dataset`'s map)."""
    import tempfile
    import time

    import rclpy

    from dels3d_ros.cli.demo import MAP_PATH_NODES
    from dels3d_ros.launch.stack import ProcessStack, StackConfig
    from dels3d_ros.nodes.dds import use_project_profile

    config = StackConfig.load()
    for spec in config.nodes:
        if spec.name in MAP_PATH_NODES:
            spec.parameters["map_path"] = str(Path(dataset) / "map")
    names = [spec.name for spec in config.nodes]
    with tempfile.TemporaryDirectory(prefix="dels3d-docs-") as tmp:
        use_project_profile()          # the transport the nodes use, to see them
        stack = ProcessStack(config, Path(tmp), echo=False)
        rclpy.init()
        try:
            graph = rclpy.create_node("docs_reference")
            deadline = time.monotonic() + 30.0
            while not set(names) <= set(graph.get_node_names()) and time.monotonic() < deadline:
                time.sleep(0.2)
            time.sleep(2.0)            # then every endpoint of theirs
            table = graph_table(graph, names)
        finally:
            rclpy.shutdown()
            stack.stop()
    return "\n".join(["# Topics and services", "",
                      "What each node of the default stack (`params/stack.yaml`) publishes, subscribes to and "
                      "serves once active, with the QoS it offers or asks for, read off the running graph. Every "
                      "node also has rclpy's parameter services and /rosout, and the lifecycle nodes the "
                      "lifecycle services (`ros2 lifecycle`), left out here.", "", *table])


PAGES = {"parameters.md": parameters_page, "cli.md": cli_page}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 naming each stale page")
    parser.add_argument("--topics", type=Path, metavar="DATASET",
                        help="also the topics page, from the default stack run on DATASET's map (starts the nodes)")
    args = parser.parse_args(argv)
    stale = []
    pages = {**PAGES, **({"topics.md": lambda: topics_page(args.topics)} if args.topics else {})}
    for name, page in pages.items():
        text, path = page().rstrip() + "\n", REFERENCE / name
        if args.check:
            if not path.is_file() or path.read_text() != text:
                stale.append(str(path))
        else:
            path.write_text(text)
            print(f"wrote {path}")
    if stale:
        print(f"error: {', '.join(stale)}: no longer what the code says; run python docs/generate_reference.py",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
