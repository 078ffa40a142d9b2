"""`dels3d bench pose`: the localization networks per frame, as the nodes run them."""

from __future__ import annotations

import argparse
import json
import sys
import time
from importlib.metadata import version
from pathlib import Path

from .bench_common import case_stats, machine_info, progress
from .options import add_device_argument


def add_parser(bsub) -> None:
    b = bsub.add_parser("pose", help="pose CNN, pose GRU and the whole correction per frame",
                        description="Along the dataset's first test drive, per frame: the pose CNN (image and "
                                    "label map in, corrected pose out, preprocessing included), the pose GRU "
                                    "(one streaming step) and the whole correction as the nodes do it (render at "
                                    "the road-rectified coarse pose at the renderer's size, the CNN and its "
                                    "iterations, the GRU), with the nodes' thread count; median and p95.")
    b.add_argument("--dataset", type=Path, default=Path("data/synthtown-small"))
    b.add_argument("--weights", type=Path, default=None, help="weights folder (default: the shipped ones)")
    b.add_argument("--threads", type=int, default=1, help="torch threads (default %(default)s, the nodes')")
    add_device_argument(b)
    b.add_argument("--iterations", type=int, default=2,
                   help="pose CNN passes in the correction case (default %(default)s, the params file's)")
    b.add_argument("--render-size", default="152x128", help="the renderer node's coarse output (default %(default)s)")
    b.add_argument("--frames", type=int, default=100)
    b.add_argument("--warmup", type=int, default=10)
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench_pose)


def cmd_bench_pose(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from ..core.datasets.format import Dataset, DatasetError
    from ..core.inference import PoseCorrector, PoseSmoother
    from ..core.noise import GpsImuNoise
    from ..core.render import renderer_for_map
    from ..core.road_prior import rectify_pose
    from ..core.semantic_map import SemanticMap
    from ..core.weights import SHIPPED_WEIGHTS
    from .render_cmd import parse_size

    weights = args.weights or SHIPPED_WEIGHTS
    try:
        ds = Dataset.load(args.dataset)
        size = parse_size(args.render_size)
        cnn = PoseCorrector(weights / "pose_cnn.safetensors", args.threads, args.device)
        gru = PoseSmoother(weights / "pose_gru.safetensors", args.threads, device=args.device)
    except (DatasetError, ValueError) as e:          # WeightsError is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    torch.set_num_threads(args.threads)
    smap = SemanticMap.load(ds.map_path)
    renderer = renderer_for_map(smap)
    cam = ds.camera.scaled(*size)
    r = ds.rounds[ds.split("test")[0]]
    n = args.warmup + args.frames
    ks = [k % len(r.frames) for k in range(n)]
    progress(f"bench pose: {n} frames of {r.name}, {args.threads} thread(s), CNN input "
              f"{cnn.input_size[0]}x{cnn.input_size[1]}, render {size[0]}x{size[1]} ...")
    images = {k: ds.image(r.name, r.frames[k]) for k in set(ks)}
    rng = np.random.default_rng(0)
    coarse = [rectify_pose(GpsImuNoise().perturb(r.poses[k], rng), smap.road_grid)[0] for k in ks]
    stamps = [r.stamps_ns[k] / 1e9 + (k // len(r.frames)) * 1000.0 for k in range(n)]

    def render(pose):
        return renderer.render(pose, cam, lod_pixels=8.0).labels
    try:
        labels = [render(p) for p in coarse]
        cases = {"pose_cnn": lambda i: cnn.correct([images[ks[i]]], [labels[i]], [coarse[i]]),
                 "pose_gru": lambda i: gru.update(stamps[i], coarse[i]),
                 "correction": lambda i: gru.update(stamps[i], cnn.refine(
                     images[ks[i]], render(coarse[i]), coarse[i], render, args.iterations))}
        results = []
        for case, fn in cases.items():
            gru.reset()
            times = []
            for i in range(n):
                t = time.perf_counter()
                fn(i)
                if i >= args.warmup:
                    times.append(time.perf_counter() - t)
            results.append(case_stats(case, times))
    finally:
        renderer.release()
    out = {"bench": "pose", "results": results, "threads": args.threads, "device": str(cnn.device),
           "iterations": args.iterations,
           "cnn_input": list(cnn.input_size), "render_size": list(size), **machine_info()}
    out["versions"]["torch"] = version("torch")
    if not args.json:
        for row in results:
            print(f"{row['case']:>12}: median {row['median_ms']:8.2f} ms   p95 {row['p95_ms']:8.2f} ms")
    print(json.dumps(out))
    return 0
