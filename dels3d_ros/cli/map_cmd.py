"""`dels3d map ...`: make and inspect semantic map folders."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from ..core.map.map_store import open_map
from ..core.map.semantic_map import MapFormatError, SemanticMap, upgrade_road_prior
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
    b.add_argument("--scheduler", help="run Eq. 1 tile by tile on Dask: 'local' (a cluster of --workers processes "
                   "on this machine) or a scheduler's address, tcp://HOST:PORT (default: one process)")
    b.add_argument("--workers", type=int, default=2, help="with --scheduler local: worker processes (default 2)")
    b.add_argument("--json", action="store_true", help="print the fusion report as JSON on the last line")
    b.set_defaults(func=cmd_build)

    m = msub.add_parser("import", help="a map folder from PCD, PLY or LAS/LAZ files with class labels",
                        description="Read labelled point clouds (PCD, PLY of any field layout, LAS/LAZ) chunk by "
                                    "chunk, map their class ids to ours, thin them to one point per voxel and write "
                                    "the map's tiles as they fill, in memory bounded by the chunk and the largest "
                                    "tile. Points mapped to void are left out; ids without a mapping are refused. "
                                    "A map without road classes is written without its road prior.")
    m.add_argument("files", type=Path, nargs="+", help=".pcd, .ply, .las or .laz files, in one frame")
    m.add_argument("--out", type=Path, required=True, help="map folder to write")
    m.add_argument("--label-field", help="the field holding class ids (default: the first of "
                   "label, semantic, class, classification)")
    m.add_argument("--class-map", help="YAML file {their id: our class name}, e.g. '{7: car-lane, 25: building}' "
                   "(name void to leave a class out), or a published table: "
                   "kitti360, apolloscape (unlisted ids void); default: the ids are ours")
    m.add_argument("--origin", type=float, nargs=3, metavar=("E", "N", "U"),
                   help="the map frame's origin in the files' frame, m (default: LAS/LAZ header offsets, else "
                   "the first chunk's centre on the tile grid when its coordinates exceed float32's mm range)")
    m.add_argument("--voxel", type=float, default=0.05, help="thinning voxel, metres; 0 keeps all "
                   "(default %(default)s)")
    m.add_argument("--tile-size", type=float, default=40.0, help="tile edge, metres (default %(default)s)")
    m.add_argument("--force", action="store_true", help="replace an existing map folder at --out")
    m.set_defaults(func=cmd_import)

    i = msub.add_parser("info", help="validate a map folder and print a summary",
                        description="Check map.yaml, then read every tile and road block once (one at a time: a "
                                    "city's map checks in constant memory); exit 2 naming the files at fault.")
    i.add_argument("map", type=Path)
    i.set_defaults(func=cmd_info)

    u = msub.add_parser("upgrade", help="store an older map's road prior per tile",
                        description="Maps written before the road prior was tiled hold it in one road_grid.npz, "
                                    "which every process that serves the map reads whole. This cuts it into one "
                                    "file per tile beside the points (the cells the same) and rewrites map.yaml. "
                                    "Older maps also load as they are.")
    u.add_argument("map", type=Path)
    u.set_defaults(func=cmd_upgrade)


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

    from ..core.labels import DEFAULT_TABLE
    from ..core.map.fusion import ConsistencyFilter, temporal_consistency
    from ..core.map.semantic_map import check_points, read_ply, voxel_downsample

    try:
        filt = ConsistencyFilter(args.delta, args.eps_d, args.same_class)
        scans = []
        for path in args.scans:
            xyz, labels = read_ply(path)
            check_points(xyz, labels, DEFAULT_TABLE, str(path))
            scans.append((xyz, labels))
        t_eq1 = time.perf_counter()
        if args.scheduler:
            from ..core.map.fusion_tiles import dask_compute, temporal_consistency_tiled

            if args.scheduler != "local" and not args.scheduler.startswith("tcp://"):
                raise ValueError(f"--scheduler {args.scheduler!r}: expected 'local' or tcp://HOST:PORT")
            xyz, labels, report = temporal_consistency_tiled(scans, filt, args.tile_size,
                                                             dask_compute(args.scheduler, args.workers))
        else:
            xyz, labels, report = temporal_consistency(scans, filt)
        eq1_s = time.perf_counter() - t_eq1
        if not len(labels):
            raise MapFormatError("Eq. 1 kept no point: are the rounds aligned, and eps_d above their spacing?")
        xyz, labels = voxel_downsample(xyz, labels, args.voxel)
        smap = SemanticMap.from_points(xyz, labels, args.tile_size)
    except (MapFormatError, ValueError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    smap.save(args.out)
    print(report.summary())
    print(f"wrote {args.out}: {smap.num_points} points in {len(smap.tiles)} tiles")
    if args.json:
        print(json.dumps({**report.as_dict(), "eq1_s": round(eq1_s, 2)}))
    return 0


def load_class_map(spec: str | None):
    """--class-map: a published table's name, or a YAML file {their id: our class name}; ValueError names it."""
    import yaml

    from ..core.labels import CLASS_MAPS, LabelMapping

    if spec is None:
        return None
    if spec in CLASS_MAPS:
        return LabelMapping.from_names(CLASS_MAPS[spec], f"the {spec} class table", strict=False)
    path = Path(spec)
    if not path.is_file():
        raise ValueError(f"--class-map {spec}: no such file (nor one of {sorted(CLASS_MAPS)})")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML: {e}") from None
    if not isinstance(doc, dict) or not doc:
        raise ValueError(f"{path}: expected a mapping {{their id: our class name}}")
    return LabelMapping.from_names(doc, str(path))


def cmd_import(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ..core.map.map_writer import MapWriterConfig, map_from_files

    if args.out.exists() and not args.force:
        print(f"error: {args.out}: exists (--force replaces it)", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        mapping = load_class_map(args.class_map)
        with tqdm(desc="map import", unit="pt", unit_scale=True) as bar:
            written = map_from_files(args.files, args.out, mapping, args.label_field,
                                    MapWriterConfig(tile_size=args.tile_size, voxel=args.voxel),
                                    None if args.origin is None else np.array(args.origin), replace=args.force,
                                    progress=bar.update)
    except (MapFormatError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    grid = "yes" if written.header.has_road else "none (no road class)"
    print(f"wrote {args.out}: {written.points} points in {written.tiles} tiles, origin "
          f"{written.header.origin.tolist()}, road prior {grid} "
          f"({time.perf_counter() - t0:.1f} s)")
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    try:
        smap = open_map(args.map)             # the index: no tile is read
    except MapFormatError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    bad = []
    for tid in sorted(smap.entries):        # each read once; the cache evicts
        try:
            smap.tiles[tid]
            if smap.has_road:
                smap.road_block(tid)
        except MapFormatError as e:
            bad.append(str(e))
    for why in bad:
        print(f"error: {why}", file=sys.stderr)
    lo, hi = smap.bounds()
    print(f"{args.map}: {smap.num_points} points, {len(smap.tiles)} tiles of {smap.tile_size} m, "
          f"bounds {lo.round(2).tolist()} .. {hi.round(2).tolist()}")
    if np.any(smap.origin):
        print(f"origin: {smap.origin.tolist()} (the map frame's origin in the survey's UTM/ENU frame; points and "
              "poses are relative to it)")
    if smap.road_grid is not None:
        print(f"road prior: one raster of {smap.road_grid.resolution} m cells (an older map: `dels3d map upgrade` "
              "stores it per tile)")
    elif smap.has_road:
        print(f"road prior: cells of {smap.road_resolution} m in "
              f"{sum(e.road is not None for e in smap.entries.values())} tiles")
    for cid, size in sorted(smap.splat_sizes.items()):
        print(f"  splat {smap.classes[cid].name:>15}: {size:.4f} m")
    return 2 if bad else 0


def cmd_upgrade(args: argparse.Namespace) -> int:
    try:
        tiles = upgrade_road_prior(args.map)
    except MapFormatError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{args.map}: " + (f"road prior stored in {tiles} tiles" if tiles is not None else "nothing to upgrade"))
    return 0
