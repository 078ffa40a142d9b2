"""`dels3d bench render` (label / depth rendering along a SynthTown drive) and `dels3d bench render-scale`
(render time and memory as the map grows)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from importlib.metadata import version
from pathlib import Path

import numpy as np

from .bench_common import case_stats, machine_info, peak_rss_mb, progress


def add_parser(bsub) -> None:
    r = bsub.add_parser("render", help="label / depth rendering along a SynthTown drive",
                        description="Render the map at the ground-truth poses of the dataset's first test round "
                                    "(the map folder must sit inside a dataset) and report per case the median and "
                                    "p95 over --frames frames after --warmup frames.")
    r.add_argument("--map", type=Path, default=Path("data/synthtown-small/map"))
    r.add_argument("--frames", type=int, default=60)
    r.add_argument("--warmup", type=int, default=5)
    r.add_argument("--reference-frames", type=int, default=10, help="frames for the (slow) numpy reference case")
    r.add_argument("--lod-pixels", type=float, default=8.0,
                   help="level of detail of the main cases, as the renderer node's default; the *_full cases draw "
                        "every point")
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=cmd_bench_render)

    sc = bsub.add_parser("render-scale", help="render time and memory as the map grows (out-of-view tiles are free)",
                         description="Street-grid maps of constant density and growing extent; the camera stays on "
                                     "the same street, so only the culled, out-of-view part grows.")
    sc.add_argument("--points", type=int, nargs="+", default=[1_000_000, 5_000_000, 10_000_000, 20_000_000])
    sc.add_argument("--frames", type=int, default=20)
    sc.add_argument("--lod-pixels", type=float, default=8.0, help="level of detail (0: every point)")
    sc.add_argument("--json", action="store_true")
    sc.set_defaults(func=cmd_bench_render_scale)


def cmd_bench_render(args: argparse.Namespace) -> int:
    from ..core.datasets.format import Dataset, DatasetError
    from ..core.map.semantic_map import SemanticMap
    from ..core.render.renderer import LabelRenderer, map_splat_table, render_reference

    try:
        dataset = Dataset.load(args.map.parent)
    except DatasetError as e:
        print(f"error: bench render needs a map inside a dataset folder (for its drive): {e}", file=sys.stderr)
        return 2
    smap = SemanticMap.load(args.map)
    rnd = dataset.rounds[(dataset.split("test") or list(dataset.rounds))[0]]
    poses = [rnd.poses[k % len(rnd.poses)] for k in range(args.warmup + args.frames)]
    progress(f"bench render: {smap.num_points} points in {len(smap.tiles)} tiles, {len(rnd.poses)} poses ...")
    t0 = time.perf_counter()
    renderer = LabelRenderer.for_map(smap)
    upload_s = time.perf_counter() - t0
    results, visible = [], []
    d = args.lod_pixels
    for case, (w, h), depth, lod in (("label_304x256", (304, 256), False, d),
                                     ("label_608x512", (608, 512), False, d),
                                     ("label_depth_608x512", (608, 512), True, d),
                                     ("label_304x256_full", (304, 256), False, None),
                                     ("label_608x512_full", (608, 512), False, None)):
        cam = dataset.camera.scaled(w, h)
        times = []
        for k, pose in enumerate(poses):
            t = time.perf_counter()
            renderer.render(pose, cam, with_depth=depth, lod_pixels=lod)
            if k >= args.warmup:
                times.append(time.perf_counter() - t)
        results.append(case_stats(case, times))
    cam = dataset.camera
    for pose in poses[args.warmup:]:
        tiles = renderer.visible_tiles(cam, pose)
        visible.append(sum(renderer.tiles[t].cpu.count for t in tiles))
    renderer.release()
    xyz, labels = smap.points()
    splat = map_splat_table(smap)
    times = []
    for pose in poses[: args.reference_frames]:
        t = time.perf_counter()
        render_reference(xyz, labels, splat, cam, pose)
        times.append(time.perf_counter() - t)
    results.append(case_stats("numpy_label_608x512", times))
    ratio = results[-1]["median_ms"] / results[2]["median_ms"]
    out = {"bench": "render", "results": results, "lod_pixels": args.lod_pixels,
           "splat_range": [round(v, 4) for v in smap.default_splat_range],
           "reference_over_gl_608x512_depth": round(ratio, 1),
           "map_points": smap.num_points, "tiles": len(smap.tiles),
           "visible_points_median": int(np.median(visible)), "upload_s": round(upload_s, 3),
           "peak_rss_mb": round(peak_rss_mb(), 1), **machine_info()}
    out["versions"]["moderngl"] = version("moderngl")
    if not args.json:
        for r in results:
            print(f"{r['case']:>22}: median {r['median_ms']:8.2f} ms   p95 {r['p95_ms']:8.2f} ms")
    print(json.dumps(out))
    return 0


def cmd_bench_render_scale(args: argparse.Namespace) -> int:
    from ..core.geometry import Pose
    from ..core.map.semantic_map import split_into_tiles
    from ..core.render.renderer import LabelRenderer, splat_table
    from ..core.synth.simple_world import SimpleWorld
    from ..core.synth.synthtown import CAMERA

    cam = CAMERA.scaled(304, 256)
    # on the first street (y = 30), looking along +x
    look = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 1.5], [0, 0, 0, 1.0]])
    rows = []
    for n in args.points:
        extent = 120.0 * np.sqrt(n / 1_000_000)
        xyz, labels = SimpleWorld(extent=extent, block=60.0, num_points=n).sample(0)
        tiles = split_into_tiles(xyz, labels, 40.0)
        del xyz, labels
        t0 = time.perf_counter()
        renderer = LabelRenderer(splat_table({}))
        for tid, tile in tiles.items():
            renderer.add_tile(tid, tile.xyz, tile.labels)
        upload = time.perf_counter() - t0
        times, visible = [], 0
        for k in range(args.frames + 3):
            m = look.copy()
            m[:3, 3] = [10.0 + k, 28.25, 1.5]
            pose = Pose.from_matrix(m)
            t = time.perf_counter()
            renderer.render(pose, cam, lod_pixels=args.lod_pixels or None)
            if k >= 3:
                times.append(time.perf_counter() - t)
            visible = sum(renderer.tiles[i].cpu.count for i in renderer.visible_tiles(cam, pose))
        rows.append({"map_points": n, "extent_m": round(extent, 1), "tiles": len(tiles),
                     "visible_points": int(visible), "upload_s": round(upload, 3),
                     **{k: v for k, v in case_stats("label_304x256", times).items() if k != "case"},
                     "peak_rss_mb": round(peak_rss_mb(), 1)})
        progress(f"{n} points: {rows[-1]['median_ms']} ms, {rows[-1]['visible_points']} visible")
        renderer.release()
        del tiles
    print(json.dumps({"bench": "render_scale", "results": rows, **machine_info()}))
    return 0
