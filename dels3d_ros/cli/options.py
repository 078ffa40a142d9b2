"""Command-line options several commands share."""

from __future__ import annotations

import argparse


def add_device_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--device", default="auto",
                   help="where the networks run: auto (CUDA when torch sees it, else the CPU; default), cpu, cuda, "
                        "cuda:N")


def checked_device(args: argparse.Namespace) -> str | None:
    """None (having printed why) when --device names a device that is not there; else its name."""
    import sys

    from ..core.devices import resolve_device

    try:
        return str(resolve_device(args.device))
    except ValueError as e:
        print(f"error: --device: {e}", file=sys.stderr)
        return None


def parse_size(text: str) -> tuple[int, int]:
    """'WxH' -> (W, H); ValueError naming the text."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
        if w <= 0 or h <= 0:
            raise ValueError
        return w, h
    except ValueError:
        raise ValueError(f"--size must look like 608x512, got {text!r}") from None


def size_text(size: tuple[int, int]) -> str:
    """(W, H) -> 'WxH', as parse_size reads it."""
    return f"{size[0]}x{size[1]}"
