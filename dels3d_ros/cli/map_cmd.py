"""`dels3d map ...`: make and inspect semantic map folders."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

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

    b = msub.add_parser("build", help="fuse LiDAR scan rounds into a semantic map (paper Eq. 1)",
                        description="Keep a point of one round only if at least a fraction DELTA of all rounds has a "
                                    "point within EPS_D of it (paper Eq. 1), thin the result to one point per voxel, "
                                    "tile it and build its road grid. Reports mover points removed and static "
                                    "points lost.")
    b.add_argument("scans", type=Path, nargs="+", help="one PLY per round (x, y, z float32 + label uint8)")
    b.add_argument("--out", type=Path, required=True, help="map folder to write")
    b.add_argument("--delta", type=float, default=0.6, help="Eq. 1 fraction of rounds (default %(default)s)")
    b.add_argument("--eps-d", type=float, default=0.025, help="Eq. 1 distance, metres (default %(default)s; "
                   "must exceed the scans' sample spacing)")
    b.add_argument("--same-class", action="store_true",
                   help="a confirming point of another round must carry the same class (stricter than the paper)")
    b.add_argument("--voxel", type=float, default=0.05, help="output thinning voxel, metres; 0 keeps all")
    b.add_argument("--tile-size", type=float, default=40.0)
    b.add_argument("--json", action="store_true", help="print the fusion report as JSON on the last line")
    b.set_defaults(func=cmd_build)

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


def cmd_build(args: argparse.Namespace) -> int:
    import json

    from ..core.fusion import ConsistencyFilter, temporal_consistency
    from ..core.labels import DEFAULT_TABLE
    from ..core.semantic_map import check_points, read_ply, voxel_downsample

    try:
        filt = ConsistencyFilter(args.delta, args.eps_d, args.same_class)
        scans = []
        for path in args.scans:
            xyz, labels = read_ply(path)
            check_points(xyz, labels, DEFAULT_TABLE, str(path))
            scans.append((xyz, labels))
        xyz, labels, report = temporal_consistency(scans, filt)
        if not len(labels):
            raise MapFormatError("Eq. 1 kept no point: are the rounds aligned, and eps_d above their spacing?")
        xyz, labels = voxel_downsample(xyz, labels, args.voxel)
        smap = SemanticMap.from_points(xyz, labels, args.tile_size)
    except (MapFormatError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    smap.save(args.out)
    print(report.summary())
    print(f"wrote {args.out}: {smap.num_points} points in {len(smap.tiles)} tiles")
    if args.json:
        print(json.dumps(report.as_dict()))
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
    if np.any(smap.origin):
        print(f"origin: {smap.origin.tolist()} (the map frame's origin in the survey's UTM/ENU frame; points and "
              "poses are relative to it)")
    if grid is not None:
        print(f"road grid: {grid.mask.shape[1]}x{grid.mask.shape[0]} cells of {grid.resolution} m, "
              f"{int(grid.mask.sum())} road cells")
    for cid, size in sorted(smap.splat_sizes.items()):
        print(f"  splat {smap.classes[cid].name:>15}: {size:.4f} m")
    return 0
