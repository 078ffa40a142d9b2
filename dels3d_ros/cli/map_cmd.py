"""`dels3d map ...`: make and inspect semantic map folders."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..core.semantic_map import MapFormatError, SemanticMap
from ..core.synth.simple_world import SimpleWorld

DEFAULT_TEST_MAP = Path("data/test-map")


def add_parser(sub) -> None:
    p = sub.add_parser("map", help="make and inspect semantic map folders")
    msub = p.add_subparsers(dest="map_command", required=True, metavar="MAP_COMMAND")

    s = msub.add_parser("simple", help="write the simple street-grid test map",
                        description="Write a procedural street-grid map (roads, curbs, facades, poles): "
                                    "the test map until SynthTown lands.")
    s.add_argument("--out", type=Path, default=DEFAULT_TEST_MAP, help="map folder to write (default %(default)s)")
    s.add_argument("--points", type=int, default=300_000, help="number of points (default %(default)s)")
    s.add_argument("--extent", type=float, default=120.0, help="side of the square area, metres (default %(default)s)")
    s.add_argument("--tile-size", type=float, default=30.0, help="tile edge, metres (default %(default)s)")
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(func=cmd_simple)

    i = msub.add_parser("info", help="validate a map folder and print a summary")
    i.add_argument("map", type=Path)
    i.set_defaults(func=cmd_info)


def write_simple_map(out: Path, points: int = 300_000, extent: float = 120.0, tile_size: float = 30.0,
                     seed: int = 0) -> SemanticMap:
    world = SimpleWorld(extent=extent, num_points=points)
    xyz, labels = world.sample(seed)
    smap = SemanticMap.from_points(xyz, labels, tile_size, camera_positions=world.camera_positions())
    smap.save(out)
    return smap


def cmd_simple(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    smap = write_simple_map(args.out, args.points, args.extent, args.tile_size, args.seed)
    print(f"wrote {args.out}: {smap.num_points} points in {len(smap.tiles)} tiles "
          f"({time.perf_counter() - t0:.1f} s)")
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    try:
        smap = SemanticMap.load(args.map)
    except MapFormatError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    lo, hi = smap.bounds()
    grid = smap.road_grid
    print(f"{args.map}: {smap.num_points} points, {len(smap.tiles)} tiles of {smap.tile_size} m, "
          f"bounds {lo.round(2).tolist()} .. {hi.round(2).tolist()}")
    if grid is not None:
        print(f"road grid: {grid.mask.shape[1]}x{grid.mask.shape[0]} cells of {grid.resolution} m, "
              f"{int(grid.mask.sum())} road cells")
    for cid, size in sorted(smap.splat_sizes.items()):
        print(f"  splat {smap.classes[cid].name:>15}: {size:.4f} m")
    return 0
