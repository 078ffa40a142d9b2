"""The `dels3d` command."""

from __future__ import annotations

import argparse
import os
import sys

from ..launch.processes import stop_on_signals
from ..nodes.dds import use_project_profile
from . import (
    bag_cmd,
    bench,
    demo,
    eval_cmd,
    export_cmd,
    import_cmd,
    map_cmd,
    record_cmd,
    render_cmd,
    soak_cmd,
    stack_cmd,
    synth_cmd,
    topic_cmd,
    train_cmd,
    view_cmd,
)

COMMANDS = (synth_cmd, map_cmd, bag_cmd, import_cmd, render_cmd, train_cmd, eval_cmd, stack_cmd, record_cmd, topic_cmd,
            export_cmd, view_cmd, bench, demo, soak_cmd)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dels3d", description="DeLS-3D: localize a camera against a semantic 3D map and segment its images.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS:
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> None:
    # Commands run inside the installed prefix: let the ament index see it even when nothing exported it.
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    use_project_profile()     # for this process's own nodes (bench, demo) and the processes it starts
    args = build_parser().parse_args(argv)
    stop_on_signals()
    try:
        code = args.func(args)
    except KeyboardInterrupt:
        code = 130
    except BrokenPipeError:   # stdout closed early (dels3d ... | head): not an error of ours
        sys.stderr.close()
        code = 0
    sys.exit(code or 0)
