"""`dels3d ARGS` run in the test's own process: the command's code as the CLI runs it, without paying a new
interpreter's imports (torch, open3d: seconds each) per call."""

import contextlib
import io
import subprocess
import sys
from unittest import mock

from dels3d_ros.cli.main import build_parser


def dels3d(*args: str) -> subprocess.CompletedProcess:
    """The command's exit status and what it printed, like subprocess.run(capture_output=True, text=True)."""
    import torch

    threads = torch.get_num_threads()            # --threads N sets the process's torch threads: give them back
    out, err = io.StringIO(), io.StringIO()
    # sys.argv as the console script sees it: the sidecars record the command that made them
    argv = mock.patch.object(sys, "argv", ["dels3d", *args])
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), argv:
        try:
            parsed = build_parser().parse_args(list(args))
            code = parsed.func(parsed) or 0
        except SystemExit as e:                  # argparse, and commands that exit with a message
            code = e.code if isinstance(e.code, int) else 2
    torch.set_num_threads(threads)
    return subprocess.CompletedProcess(["dels3d", *args], code, out.getvalue(), err.getvalue())
