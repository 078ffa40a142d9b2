"""`dels3d record`: the recorder node in this process."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser("record", help="record topics into a rosbag2/MCAP directory until Ctrl-C",
                       description="Record the given topics, as received, into a new rosbag2 directory (MCAP). "
                                   "Ctrl-C or SIGTERM closes the file; rosbags and the mcap readers open it.")
    p.add_argument("topics", nargs="+")
    p.add_argument("--out", type=Path, required=True, help="bag directory to create")
    p.set_defaults(func=cmd_record)


def cmd_record(args: argparse.Namespace) -> int:
    from ..nodes.recorder import Recorder
    from ..nodes.runner import run_node

    return run_node(Recorder, ["--ros-args", "-p", f"output:={args.out}", "-p", f"topics:={json.dumps(args.topics)}"])
