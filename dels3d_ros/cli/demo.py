"""`dels3d demo`: the map server on the default map, and a separate client that receives the
latched map and fetches tiles as it drives along a road."""

from __future__ import annotations

import argparse
import os
import random
import time
from pathlib import Path

import numpy as np

from .processes import start_node, stop
from .synth_cmd import ensure_dataset


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="run the demo: map_server + a client process, then print a summary",
                       description="Start map_server on the SynthTown small map (generated on first run, about "
                                   "2 minutes, then reused), receive "
                                   "its latched cloud, road grid and info in this process, fetch tiles along a "
                                   "drive through the differential tile service, print a summary and exit.")
    p.add_argument("--map", type=Path, help="map folder (default: the map of data/synthtown-small)")
    p.add_argument("--params", type=Path, default=Path("params/map_server.yaml"), help="map_server params file")
    p.add_argument("--radius", type=float, default=40.0, help="tile request radius, metres (default %(default)s)")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for the map (default %(default)s)")
    p.set_defaults(func=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from ..nodes.map_client import MapClient

    if args.map is None:
        args.map = ensure_dataset("small") / "map"
    # A graph of its own: another running stack on this machine must not answer the demo's requests.
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(1, 100)))
    print(f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} (export it to watch the demo's topics)", flush=True)
    server = start_node("map_server", {"map_path": str(args.map)}, args.params if args.params.is_file() else None)
    rclpy.init()
    client = MapClient("demo_map_client")
    executor = SingleThreadedExecutor()
    executor.add_node(client)
    try:
        t0 = time.monotonic()
        if not client.wait_for_map(executor, args.timeout):
            code = server.poll()
            why = f"map_server exited with code {code}" if code is not None else "timed out"
            print(f"error: no latched map received ({why})")
            return 1
        latched_s = time.monotonic() - t0
        info = client.info
        lo, hi = np.array([info.min.x, info.min.y]), np.array([info.max.x, info.max.y])
        y = lo[1] + 0.5 * (hi[1] - lo[1])
        print(f"map: {info.num_points} points in {len(info.tiles)} tiles of {info.tile_size:g} m, "
              f"{len(info.classes)} classes; viewer cloud {client.cloud.width} points; road grid "
              f"{client.road_grid.width}x{client.road_grid.height} cells of {client.road_grid.resolution:g} m "
              f"(received {latched_s:.2f} s after start)")
        latencies = []
        for x in np.linspace(lo[0], hi[0], 5):
            t = time.perf_counter()
            try:
                res = client.fetch_tiles(executor, (x, y), args.radius)
            except TimeoutError as e:
                print(f"error: {e}")
                return 1
            latencies.append((time.perf_counter() - t) * 1e3)
            pts = sum(len(v[1]) for v in client.tiles.values())
            print(f"  at ({x:6.1f}, {y:6.1f}) r={args.radius:g}: +{len(res.new_tiles)} tiles, "
                  f"-{len(res.ids_to_remove)} dropped, holding {len(client.tiles)} tiles / {pts} points "
                  f"({latencies[-1]:.1f} ms)")
        print(f"demo ok: {len(latencies)} tile requests, median {np.median(latencies):.1f} ms")
        return 0
    finally:
        executor.shutdown()
        client.destroy_node()
        rclpy.try_shutdown()
        stop(server)
