"""`dels3d eval heading`: how the pose CNN answers a heading error it is given, turning frames apart."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_parser(esub) -> None:
    h = esub.add_parser("heading", help="how far one pose CNN pass takes back a given heading error, on turns apart",
                        description="The coarse pose set to each test frame's truth turned by -D, 0 and +D degrees "
                                    "about the map's vertical (no other error, no road prior), one pose CNN pass. "
                                    "Per turning frames (true yaw rate over 10 deg/s) and straight ones: the median "
                                    "share of the offset left, (e(+D) - e(-D)) / 2D (0: taken back whole; 1: not "
                                    "seen), and the median heading error the pass adds to the truth itself.")
    h.add_argument("--dataset", type=Path, default=Path("data/synthtown-small"))
    h.add_argument("--weights", type=Path, default=None,
                   help="pose CNN weights file (default: the one the package ships)")
    h.add_argument("--offset-deg", type=float, default=6.0, help="D (default %(default)s)")
    h.add_argument("--split", default="test")
    h.add_argument("--threads", type=int, default=0, help="torch threads (default: every core)")
    h.add_argument("--json", action="store_true")
    h.set_defaults(func=cmd_eval_heading)


def cmd_eval_heading(args: argparse.Namespace) -> int:
    from ..core.datasets.format import Dataset, DatasetError
    from ..core.evaluation.heading_response import heading_response
    from ..core.localization.inference import PoseCorrector, RenderAndCorrect
    from ..core.map.map_store import load_map
    from ..core.render.renderer import renderer_for_map
    from ..core.weights import SHIPPED_WEIGHTS, WeightsError

    try:
        ds = Dataset.load(args.dataset)
        rounds = [ds.rounds[n] for n in ds.split(args.split)]
        if not rounds:
            raise DatasetError(f"{args.dataset}: no {args.split!r} rounds")
        if not 0 < args.offset_deg <= 45:
            raise ValueError(f"--offset-deg must be in (0, 45], got {args.offset_deg}")
        corrector = PoseCorrector(args.weights or SHIPPED_WEIGHTS / "pose_cnn.safetensors", args.threads)
    except (DatasetError, ValueError, WeightsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    renderer = renderer_for_map(load_map(ds.map_path))
    try:
        result = heading_response(rounds, RenderAndCorrect(ds, corrector, renderer), args.offset_deg)
    finally:
        renderer.release()
    for name, row in result.items():
        print(f"{name}: {row['frames']} frames, offset left {row['offset_left_median']}, "
              f"error from the truth {row['error_from_truth_median_deg']} deg")
    if args.json:
        print(json.dumps({"eval": "heading", "dataset": str(args.dataset), "offset_deg": args.offset_deg, **result}))
    return 0
