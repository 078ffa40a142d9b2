"""`dels3d bench pose`: the localization networks per frame, as the nodes run them."""

from __future__ import annotations

import argparse
import json
import sys
import time
from importlib.metadata import version
from pathlib import Path

from ..core.camera import COARSE_LABEL_MAP_SIZE
from .bench_common import case_stats, machine_info, progress
from .options import add_device_argument, parse_size, size_text


def add_parser(bsub) -> None:
    b = bsub.add_parser("pose", help="pose CNN, pose GRU and the whole correction per frame",
                        description="Along the dataset's first test drive, per frame: the pose CNN (image and "
                                    "label map in, corrected pose out, preprocessing included), the pose GRU "
                                    "(one streaming step) and the whole correction as the nodes do it (render at "
                                    "the road-rectified coarse pose at the renderer's size, the CNN and its "
                                    "iterations, the GRU), with the nodes' thread count; median and p95. With "
                                    "--align, the alignment too, as pose_cnn runs it with align (its tracker along "
                                    "the drive with the car's odometry, the search where it loses the track): the "
                                    "segment CNN and the alignment apart, the alignment's parts, and the share of "
                                    "frames it tracked.")
    b.add_argument("--dataset", type=Path, default=Path("data/synthtown-small"))
    b.add_argument("--weights", type=Path, default=None, help="weights folder (default: the shipped ones)")
    b.add_argument("--threads", type=int, default=1, help="torch threads (default %(default)s, the nodes')")
    add_device_argument(b)
    b.add_argument("--iterations", type=int, default=2,
                   help="pose CNN passes in the correction case (default %(default)s, the params file's)")
    b.add_argument("--render-size", default=size_text(COARSE_LABEL_MAP_SIZE),
                   help="the renderer node's coarse output (default %(default)s)")
    b.add_argument("--frames", type=int, default=100)
    b.add_argument("--warmup", type=int, default=10)
    b.add_argument("--align", action="store_true", help="also time the alignment (pose_cnn's align)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench_pose)


def cmd_bench_pose(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from ..core.datasets.format import Dataset, DatasetError
    from ..core.localization.inference import PoseCorrector, PoseSmoother
    from ..core.map.road_prior import rectify_pose
    from ..core.map.semantic_map import SemanticMap
    from ..core.noise import GpsImuNoise
    from ..core.render.renderer import renderer_for_map
    from ..core.weights import SHIPPED_WEIGHTS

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
        if args.align:
            results += _alignment_cases(ds, r, ks, images, coarse, stamps, cnn, render, renderer, smap, weights,
                                        args)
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


def _alignment_cases(ds, r, ks, images, coarse, stamps, cnn, render, renderer, smap, weights, args) -> list[dict]:
    """The segment CNN and the alignment (the tracker, odometry drawn around the truth) per frame, as pose_cnn."""
    import numpy as np

    from ..core.geometry import Pose
    from ..core.localization.align_track import AlignmentTrack, configs_for
    from ..core.localization.inference import ResidualCovariance, Segmenter
    from ..core.localization.odometry import OdometryNoise, odometry_motions
    from ..core.render.renderer import map_splat_table

    segmenter = Segmenter(weights / "segnet.safetensors", args.threads, args.device)

    def render_for_alignment(pose, camera, lod_pixels):
        out = renderer.render(pose, camera, with_depth=True, lod_pixels=lod_pixels)
        return out.labels, out.depth
    track = AlignmentTrack(render_for_alignment, ds.camera, *configs_for(segmenter.input_size, ds.camera),
                           splat=map_splat_table(smap))
    motions = odometry_motions([r.poses[k] for k in ks], np.asarray(stamps), OdometryNoise(),
                               np.random.default_rng(1))
    covariance = ResidualCovariance.for_passes(args.iterations)
    seg_times, align_times, parts, modes = [], [], [], []
    for i, k in enumerate(ks):
        pose = cnn.refine(images[k], render(coarse[i]), coarse[i], render, args.iterations)
        cov, _ = covariance.update(stamps[i], pose)
        t = time.perf_counter()
        labels = segmenter.segment([images[k]])[0]
        t1 = time.perf_counter()
        motion = None if i == 0 or k == 0 else Pose.from_matrix(motions[i])   # a lap's start: no odometry across it
        out = track.update(stamps[i], labels, pose, cov, motion)
        t2 = time.perf_counter()
        if i >= args.warmup:
            seg_times.append(t1 - t)
            align_times.append(t2 - t1)
            parts.append(out.result.timings_ms)
            modes.append(out.mode)
    align = case_stats("alignment", align_times)
    align["parts_median_ms"] = {p: round(float(np.median([d.get(p, 0.0) for d in parts])), 2)
                                for p in sorted({p for d in parts for p in d})}
    align["modes"] = {m: round(modes.count(m) / len(modes), 3) for m in sorted(set(modes))}
    tracked = [a for a, m in zip(align_times, modes, strict=True) if m == "track"]
    rows = [case_stats("segment_cnn", seg_times), align]
    if tracked:
        rows.append(case_stats("alignment_tracked", tracked))
    return rows
