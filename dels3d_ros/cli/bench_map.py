"""`dels3d bench map`: tiling, the road grid, tile queries, save and load of a generated street-grid map."""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from .bench_common import machine_info, median_time, peak_rss_mb, print_result, progress


def add_parser(bsub) -> None:
    m = bsub.add_parser("map", help="map tiling, road grid, tile queries and memory",
                        description="Generate a street-grid map of --points points, then time tiling, the road "
                                    "grid (mask + exact nearest-road-cell transform), tile queries, save and load.")
    m.add_argument("--points", type=int, default=10_000_000)
    m.add_argument("--extent", type=float, default=400.0, help="side of the square area, metres")
    m.add_argument("--tile-size", type=float, default=50.0)
    m.add_argument("--repeats", type=int, default=3, help="runs of each timed step; the median is reported")
    m.add_argument("--queries", type=int, default=1000, help="tile queries timed")
    m.add_argument("--radius", type=float, default=100.0, help="tile query radius, metres")
    m.add_argument("--json", action="store_true", help="print only progress to stderr and the JSON object")
    m.add_argument("--dataset", type=Path, action="append",
                   help="instead: map_server and the renderer on this dataset's map, fed its test drive (repeat "
                        "for several maps in one run, the first the baseline: e.g. small, then a city)")
    m.add_argument("--frames", type=int, default=60, help="with --dataset: frames of the drive played")
    m.add_argument("--rate", type=float, default=5.0, help="with --dataset: frames per second")
    m.add_argument("--bags", type=Path, default=Path("data/bags"),
                   help="with --dataset: where each drive bag is exported once (default %(default)s)")
    m.set_defaults(func=cmd_bench_map)


def cmd_bench_map(args: argparse.Namespace) -> int:
    if args.dataset:
        from .bench_serve import bench_serving

        print_result({**bench_serving(args.dataset, args.frames, args.rate, args.bags), **machine_info()},
                     args.json)
        return 0
    from ..core.map.road_prior import RoadGrid
    from ..core.map.semantic_map import SemanticMap, differential_tiles, split_into_tiles
    from ..core.synth.simple_world import SimpleWorld

    progress(f"bench map: sampling {args.points} points over {args.extent:g} m ...")
    world = SimpleWorld(extent=args.extent, block=80.0, num_points=args.points)
    xyz, labels = world.sample(0)
    rss_input = peak_rss_mb()
    progress("tiling ...")
    tiling_s, tiles = median_time(lambda: split_into_tiles(xyz, labels, args.tile_size), args.repeats)
    progress("road grid ...")
    mask_s, grid = median_time(lambda: RoadGrid.build(xyz, labels), args.repeats)

    def transform():
        grid._nearest = None
        return grid.nearest_road_cell
    nearest_s, _ = median_time(transform, args.repeats)
    smap = SemanticMap(tiles, args.tile_size, road_grid=grid)

    progress(f"{args.queries} tile queries ...")
    rng = np.random.default_rng(0)
    centres = rng.uniform(0, args.extent, (args.queries, 2))
    held: list[str] = []
    lat = []
    for c in centres:
        t = time.perf_counter()
        new, drop = differential_tiles(smap, c, args.radius, held)
        lat.append((time.perf_counter() - t) * 1e3)
        held = sorted((set(held) - set(drop)) | set(new))
    rect = []
    for c in centres[:200]:
        t = time.perf_counter()
        grid.move_onto_road(np.array([c[0], c[1], 1.5]))
        rect.append((time.perf_counter() - t) * 1e6)

    progress("save + load ...")
    with tempfile.TemporaryDirectory() as tmp:
        save_s, _ = median_time(lambda: smap.save(Path(tmp) / "map"), 1)
        load_s, _ = median_time(lambda: SemanticMap.load(Path(tmp) / "map"), 1)

    h, w = grid.mask.shape
    result = {
        "bench": "map", "points": int(len(labels)), "tiles": len(tiles), "tile_size_m": args.tile_size,
        "tiling_s": round(tiling_s, 4),
        "road_grid_cells": int(h * w), "road_grid_mask_s": round(mask_s, 4),
        "road_grid_offsets_s": round(nearest_s, 4), "road_grid_build_s": round(mask_s + nearest_s, 4),
        "tile_query_median_ms": round(float(np.median(lat)), 4),
        "tile_query_p95_ms": round(float(np.percentile(lat, 95)), 4),
        "tile_query_radius_m": args.radius, "move_onto_road_median_us": round(float(np.median(rect)), 2),
        "save_s": round(save_s, 3), "load_s": round(load_s, 3),
        "peak_rss_mb": round(peak_rss_mb(), 1), "input_rss_mb": round(rss_input, 1),
        "repeats": args.repeats, **machine_info(),
    }
    print_result(result, args.json)
    return 0
