"""Writes the docs' reference pages from the code: every node's parameters (its Param table) and every `dels3d`
command's --help. `--check` writes nothing and fails, naming the page, when a page no longer matches the code."""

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

    os.environ["COLUMNS"] = HELP_WIDTH
    lines = ["# The dels3d command", "",
             "Every subcommand's `--help`, as `dels3d ... --help` prints it.", ""]
    for prog, parser in _commands(build_parser(), "dels3d"):
        lines += [f"{'#' * (prog.count(' ') + 2)} {prog}", "", "```text", parser.format_help().rstrip(), "```", ""]
    return "\n".join(lines)


PAGES = {"parameters.md": parameters_page, "cli.md": cli_page}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 naming each stale page")
    args = parser.parse_args(argv)
    stale = []
    for name, page in PAGES.items():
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
