"""`dels3d bench seg`: the segment CNN (with its label prior) and the LR-ASPP baseline per frame, as the
segmenter node runs them."""

from __future__ import annotations

import argparse
import json
import sys
import time
from importlib.metadata import version
from pathlib import Path

from .bench_common import case_stats, machine_info, progress
from .options import add_device_argument

CASES = {"segcnn": "segnet_pose_rnn", "segcnn_wo_pose": "segnet", "lraspp": "lraspp"}


def add_parser(bsub) -> None:
    b = bsub.add_parser("seg", help="segment CNN and LR-ASPP per frame",
                        description="Along the dataset's first test drive, per frame: the segment CNN with the label "
                                    "map rendered at the true pose (segcnn), without it (segcnn_wo_pose) and the "
                                    "LR-ASPP MobileNetV3-Large baseline (lraspp), each as the segmenter node runs it "
                                    "(resize to the input size, network, class ids), interleaved frame by frame in "
                                    "one run with the node's thread count; median and p95. Weights from --weights; "
                                    "a model without them is timed untrained (its speed does not depend on them) "
                                    "and the JSON says so.")
    b.add_argument("--dataset", type=Path, default=Path("data/synthtown-small"))
    b.add_argument("--weights", type=Path, default=None, help="weights folder (default: the shipped ones)")
    b.add_argument("--threads", type=int, default=1, help="torch threads (default %(default)s, the node's)")
    add_device_argument(b)
    b.add_argument("--frames", type=int, default=60)
    b.add_argument("--warmup", type=int, default=5)
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench_seg)


def _segmenter(path: Path, stem: str, threads: int, device: str):
    """The Segmenter from path, or one around an untrained network of the same architecture."""
    from ..core.localization.inference import Segmenter
    from ..core.models.lraspp import LRASPP
    from ..core.models.segnet import SegCNN, SegCNNConfig
    from ..core.weights import save_weights

    if path.is_file():
        return Segmenter(path, threads, device), str(path)
    import tempfile

    net = LRASPP() if stem == "lraspp" else SegCNN(SegCNNConfig(with_prior=stem != "segnet"))
    with tempfile.TemporaryDirectory() as tmp:
        side = {"model": "lraspp" if stem == "lraspp" else "segnet", "config": vars(net.config)}
        save_weights(Path(tmp) / "net.safetensors", net.state_dict(), side)
        return Segmenter(Path(tmp) / "net.safetensors", threads, device), "none (untrained; timed for speed only)"


def cmd_bench_seg(args: argparse.Namespace) -> int:
    import cv2
    import torch

    from ..core.datasets.format import Dataset, DatasetError
    from ..core.map.semantic_map import SemanticMap
    from ..core.render.renderer import renderer_for_map
    from ..core.weights import SHIPPED_WEIGHTS

    weights = args.weights or SHIPPED_WEIGHTS
    try:
        ds = Dataset.load(args.dataset)
        models = {case: _segmenter(weights / f"{stem}.safetensors", stem, args.threads, args.device)
                  for case, stem in CASES.items()}
    except (DatasetError, ValueError) as e:          # WeightsError is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    torch.set_num_threads(args.threads)
    size = models["segcnn"][0].input_size
    r = ds.rounds[ds.split("test")[0]]
    n = args.warmup + args.frames
    ks = [k % len(r.frames) for k in range(n)]
    progress(f"bench seg: {n} frames of {r.name}, {args.threads} thread(s), input {size[0]}x{size[1]} ...")
    smap = SemanticMap.load(ds.map_path)
    renderer = renderer_for_map(smap)
    try:
        cam = ds.camera.scaled(*size)
        priors = {k: renderer.render(r.poses[k], cam, lod_pixels=8.0).labels for k in set(ks)}
    finally:
        renderer.release()
    images = {k: ds.image(r.name, r.frames[k]) for k in set(ks)}
    times = {case: [] for case in models}
    for i, k in enumerate(ks):
        for case, (seg, _) in models.items():
            t = time.perf_counter()
            seg.segment([cv2.resize(images[k], size, interpolation=cv2.INTER_AREA)], [priors[k]])
            if i >= args.warmup:
                times[case].append(time.perf_counter() - t)
    results = [case_stats(case, t) for case, t in times.items()]
    out = {"bench": "seg", "results": results, "threads": args.threads, "device": args.device, "input_size": list(size),
           "weights": {case: source for case, (_, source) in models.items()},
           **machine_info()}
    out["versions"]["torch"] = version("torch")
    if not args.json:
        for row in results:
            print(f"{row['case']:>15}: median {row['median_ms']:8.2f} ms   p95 {row['p95_ms']:8.2f} ms")
    print(json.dumps(out))
    return 0
