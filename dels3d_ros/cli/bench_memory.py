"""`dels3d bench memory MAP`: the resident memory of the nodes that hold a map (map_server, and pose_cnn with a
second pass), each started by itself on MAP, once it is up."""

from __future__ import annotations

import argparse
import json
import subprocess
import threading
import time
from pathlib import Path

from .bench_common import machine_info, progress

NODES = {  # node: (parameters besides map_path, the log line that says it is up)
    "map_server": ({}, "viewer cloud:"),     # up once every tile was read for the viewer cloud
    "pose_cnn": ({"iterations": 2}, "pose CNN from"),
}


def add_parser(bsub) -> None:
    b = bsub.add_parser("memory", help="resident memory of map_server and pose_cnn on a map",
                        description="Start map_server, then pose_cnn with iterations 2 (its second pass renders "
                                    "from the map), each by itself on MAP; report each one's resident set once "
                                    "it is up, and how long that took.")
    b.add_argument("map", type=Path)
    b.add_argument("--settle-s", type=float, default=2.0, help="wait this long after the node is up (default 2)")
    b.add_argument("--json", action="store_true", help="print only progress to stderr and the JSON object")
    b.set_defaults(func=cmd_bench_memory)


def node_rss_mb(name: str, params: dict, ready: str, settle_s: float, timeout_s: float = 300.0) -> dict:
    import psutil

    from ..launch.processes import start_node, stop_all

    t0 = time.perf_counter()
    proc = start_node(name, params, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    up, lines = threading.Event(), []

    def read() -> None:
        for line in proc.stdout:
            lines.append(line)
            if ready in line:
                up.set()

    threading.Thread(target=read, daemon=True).start()
    try:
        if not up.wait(timeout_s):
            raise RuntimeError(f"{name} did not say {ready!r} within {timeout_s} s: {''.join(lines[-20:])}")
        up_s = time.perf_counter() - t0
        time.sleep(settle_s)
        p = psutil.Process(proc.pid)
        rss = p.memory_info().rss + sum(c.memory_info().rss for c in p.children(recursive=True))
    finally:
        stop_all({name: proc})
    return {"rss_mb": round(rss / 2**20, 1), "up_s": round(up_s, 2)}


def cmd_bench_memory(args: argparse.Namespace) -> int:
    from ..core.map.map_store import open_map

    smap = open_map(args.map)
    result = {"bench": "memory", "map": str(args.map), "map_points": smap.num_points, "map_tiles": len(smap.tiles)}
    for name, (params, ready) in NODES.items():
        progress(f"bench memory: {name} on {args.map} ...")
        result[name] = node_rss_mb(name, {"map_path": str(args.map), **params}, ready, args.settle_s)
    result.update(machine_info())
    if not args.json:
        for name in NODES:
            print(f"{name:>12}: {result[name]['rss_mb']} MB resident, up in {result[name]['up_s']} s")
    print(json.dumps(result))
    return 0
