"""`dels3d eval ...`: accuracy on held-out data, with the commands' JSON on the last line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..core.camera import REFINED_LABEL_MAP_SIZE
from ..core.evaluation.protocol import POSE_METHODS, SEG_METHODS
from .bag_cmd import add_car_arguments, car_recording
from .options import add_device_argument, checked_device, parse_size, size_text


def add_parser(sub) -> None:
    from . import eval_heading, eval_outage, eval_restarts

    p = sub.add_parser("eval", help="evaluate on a dataset's test rounds")
    esub = p.add_subparsers(dest="eval_command", required=True, metavar="WHAT")
    for add in (_add_render, _add_pose, _add_seg, _add_pose_files, eval_outage.add_parser, eval_restarts.add_parser,
                eval_heading.add_parser):
        add(esub)


def _add_render(esub) -> None:
    r = esub.add_parser("render", help="label maps rendered at the ground-truth pose vs the ground-truth labels",
                        description="Render the dataset's map at the ground-truth poses of its test rounds and "
                                    "compare with the ground-truth labels over the pixels of static classes a map "
                                    "can hold (sky and movers left out): the fraction of them the render labels "
                                    "(coverage), the accuracy where it labels, and the pixel accuracy with holes "
                                    "counted wrong.")
    r.add_argument("--dataset", type=Path, default=Path("data/synthtown-small"))
    r.add_argument("--every", type=int, default=4, help="use every N-th frame (default %(default)s)")
    r.add_argument("--size", default="608x512")
    r.add_argument("--splat-range", type=float, nargs=2, metavar=("MIN", "MAX"),
                   help="world splat sizes (m) the map's Eq. 2 sizes are mapped into (default: derived from the "
                        "map's point spacing, as the renderer node does)")
    r.add_argument("--lod-pixels", type=float, default=8.0,
                   help="level of detail, as the renderer node's default; 0 draws every point")
    r.add_argument("--per-class", action="store_true", help="coverage and accuracy per class, printed and in the JSON")
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=cmd_eval_render)


def _add_pose(esub) -> None:
    po = esub.add_parser("pose", help="median pose errors of a pose source on the test rounds, over simulations",
                         description="The paper's protocol (Sec. 5): simulated GPS/IMU noise around the ground truth "
                                     "of every test frame, median translation error and median rotation angle per "
                                     "simulation, then their mean and S.D. over the simulations. Methods: 'noisy' "
                                     "(the simulated GPS/IMU pose itself: the paper's 'Noisy pose' row), "
                                     "'road-prior' (that pose moved onto the road, Sec. 4.2, as the renderer does) "
                                     "and 'kalman' (the noisy poses of each round through a causal "
                                     "constant-velocity Kalman filter, the paper's temporal baseline). Each row also "
                                     "gives the pixel accuracy of the label maps rendered at its poses, over the "
                                     "static classes a map can hold (sky left out, holes wrong), Table 1's column.")
    po.add_argument("--dataset", type=Path, default=Path("data/synthtown-small"))
    po.add_argument("--method", choices=[*POSE_METHODS, "all"], default=["noisy"], nargs="+",
                    help="one row, several (they share what they have in common, e.g. the pose CNN's and the "
                         "alignment's poses), or 'all' for the whole table (rows without weights are skipped and "
                         "named)")
    po.add_argument("--weights", type=Path, default=None,
                    help="folder of the learned methods' weights (default: the ones the package ships)")
    po.add_argument("--threads", type=int, default=0, help="torch threads (default: every core)")
    add_device_argument(po)
    po.add_argument("--split", default="test", help="rounds to evaluate (tune on 'train', report 'test')")
    po.add_argument("--accel-sigma", type=float,
                    help="kalman: white acceleration noise, m/s^2 (default: the filter's, tuned on SynthTown)")
    po.add_argument("--angular-accel-sigma", type=float,
                    help="kalman: white angular acceleration noise, rad/s^2 (default: the filter's)")
    po.add_argument("--render-size", default=size_text(REFINED_LABEL_MAP_SIZE),
                    help="size of the label maps rendered at each row's poses (default %(default)s, the renderer's)")
    po.add_argument("--render-every", type=int, default=1, help="render every N-th frame (default %(default)s)")
    po.add_argument("--no-render", action="store_true", help="skip the render pixel-accuracy column")
    po.add_argument("--simulations", type=int, default=10)
    po.add_argument("--seed", type=int, default=0, help="simulation k uses seed + k")
    po.add_argument("--no-odometry", action="store_true",
                    help="give a pose GRU that takes the car's odometry none (as on a car without /vehicle/twist)")
    po.add_argument("--json", action="store_true")
    add_car_arguments(po)
    po.set_defaults(func=cmd_eval_pose)


def _add_seg(esub) -> None:
    se = esub.add_parser("seg", help="segmentation scores of a segmenter on the test rounds (Table 2)",
                         description="The paper's Table 2 on the test rounds: mIoU, pixel accuracy, mean class "
                                     "accuracy and per-class IoU over the labelled pixels, at the segmenter's input "
                                     "size. Rows: lraspp (the baseline, image alone), render_pose_rnn (the label map "
                                     "rendered at the CNN + GRU poses, alone), segcnn_wo_pose (the segment CNN, "
                                     "image alone) and the segment CNN with the label map rendered at the true pose "
                                     "(gt), the pose CNN's poses or the CNN + GRU's. Rows whose poses come from "
                                     "simulated GPS/IMU noise: mean +- S.D. over the simulations. ms_per_frame: "
                                     "the network alone, one 304 x 256 frame, every row timed in this run.")
    se.add_argument("--dataset", type=Path, default=Path("data/synthtown-small"))
    se.add_argument("--method", choices=[*SEG_METHODS, "all"], default="all")
    se.add_argument("--weights", type=Path, default=None,
                    help="folder of the segmentation and localization weights (default: the package's)")
    se.add_argument("--threads", type=int, default=1, help="torch threads (default %(default)s, the node's)")
    add_device_argument(se)
    se.add_argument("--split", default="test")
    se.add_argument("--every", type=int, default=1, help="use every N-th frame (default %(default)s)")
    se.add_argument("--simulations", type=int, default=10)
    se.add_argument("--seed", type=int, default=0, help="simulation k uses seed + k")
    se.add_argument("--json", action="store_true")
    se.set_defaults(func=cmd_eval_seg)


def _add_pose_files(esub) -> None:
    pf = esub.add_parser("pose-files", help="score ApolloScape self-localization result files (eval_pose.py)",
                         description="Score pose result files in the ApolloScape self-localization layout "
                                     "(<dir>/<scene>/.../Record*/Camera 5.txt, lines '<image> roll,pitch,yaw,x,y,z') "
                                     "against ground-truth files in the same layout, as the official toolkit's "
                                     "eval_pose.py does: per scene the median translation error (m) and the median "
                                     "rotation angle (deg). Prints its table and writes its res.txt format.")
    pf.add_argument("--gt", type=Path, required=True, help="ground-truth folder of scenes (e.g. Test_gt)")
    pf.add_argument("--est", type=Path, required=True, help="results folder of the same scenes (e.g. Test)")
    pf.add_argument("--res-file", type=Path, help="also write '<scene> xyz,rot' lines here, as res.txt")
    pf.add_argument("--json", action="store_true")
    pf.set_defaults(func=cmd_eval_pose_files)


def cmd_eval_pose_files(args: argparse.Namespace) -> int:
    from ..core.datasets.apollo_eval import score_scenes
    from ..core.datasets.format import DatasetError

    try:
        scores = score_scenes(args.gt, args.est)
    except (DatasetError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{'scene_name':>10s}: {'xyz':>5s} {'rot':>5s}")
    for scene, (xyz, rot) in scores.items():
        print(f"{scene:>10s}: {xyz:5.4f} {rot:5.4f}")
    if args.res_file:
        args.res_file.write_text("".join(f"{s} {xyz:.4f},{rot:.4f}\n" for s, (xyz, rot) in scores.items()))
    if args.json:
        print(json.dumps({"eval": "pose_files", "scenes": {s: {"median_translation_m": v[0], "median_rotation_deg":
                                                                v[1]} for s, v in scores.items()}}))
    return 0


def cmd_eval_render(args: argparse.Namespace) -> int:
    from ..core.datasets.format import Dataset, DatasetError
    from ..core.evaluation.protocol import RenderAccuracy
    from ..core.map.map_store import load_map

    try:
        ds = Dataset.load(args.dataset)
        w, h = parse_size(args.size)
    except (DatasetError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    smap = load_map(ds.map_path)
    lo, hi = args.splat_range or smap.default_splat_range
    names = ds.split("test")
    accuracy = RenderAccuracy(ds, names, smap, (w, h), args.every, args.lod_pixels or None, (lo, hi))
    try:
        scores = accuracy.scores([p for name in names for p in ds.rounds[name].poses])
    finally:
        accuracy.release()
    result = {"eval": "render", "dataset": str(args.dataset), "size": [w, h],
              "splat_range": [round(lo, 4), round(hi, 4)], "lod_pixels": args.lod_pixels,
              "denominator": "ground-truth pixels of static classes a map can hold (sky and movers left out)",
              **scores.summary()}
    if args.per_class:
        result["per_class"] = scores.per_class()
    if not args.json:
        print(f"{scores.frames} test frames at {w}x{h}, splats {lo:.3f}-{hi:.3f} m: the render labels "
              f"{result['coverage_of_static_pixels']:.1%} of the static pixels a map can hold (sky left out), "
              f"{result['pixel_accuracy_where_rendered']:.1%} of them correctly; pixel accuracy with holes "
              f"counted wrong {result['pixel_accuracy']:.1%}")
        if args.per_class:
            print(f"  {'class':16s} {'share':>7s} {'coverage':>9s} {'accuracy':>9s}")
            for name, v in sorted(result["per_class"].items(), key=lambda kv: -kv[1]["share"]):
                print(f"  {name:16s} {v['share']:7.1%} {v['coverage']:9.1%} {v['accuracy_where_rendered']:9.1%}")
    print(json.dumps(result))
    return 0


def cmd_eval_pose(args: argparse.Namespace) -> int:
    from ..core.datasets.car_view import CarView
    from ..core.datasets.format import Dataset, DatasetError
    from ..core.evaluation.protocol import PoseMethods, RenderAccuracy
    from ..core.map.map_store import load_map
    from ..core.models.kalman import ConstantVelocityKalman
    from ..core.weights import WeightsError

    if args.simulations < 1:
        print("error: --simulations must be >= 1", file=sys.stderr)
        return 2
    try:
        ds = Dataset.load(args.dataset)
        size = parse_size(args.render_size)
    except (DatasetError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    names = ds.split(args.split)
    rounds = [ds.rounds[name] for name in names]
    smap = load_map(ds.map_path)
    tuning = {"accel_sigma": args.accel_sigma, "angular_accel_sigma": args.angular_accel_sigma}
    kalman = ConstantVelocityKalman(**{k: v for k, v in tuning.items() if v is not None})
    view = CarView(car_recording(args), ds.camera)
    device = checked_device(args)
    if device is None:
        return 2
    methods = PoseMethods(ds, smap, args.weights, args.threads, kalman,
                          image_view=None if view.identity else view.image, device=device,
                          odometry=not args.no_odometry)
    table = "all" in args.method or len(args.method) > 1
    render = None if args.no_render else RenderAccuracy(ds, names, smap, size, args.render_every)
    try:
        rows = _pose_rows(args, methods, rounds, render, view)
    except WeightsError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        methods.release()
        if render is not None:
            render.release()
    common = {"eval": "pose", "dataset": str(args.dataset), "split": args.split, "device": device,
              "frames": sum(len(r.poses) for r in rounds), "simulations": args.simulations, "seed": args.seed}
    if not view.identity:          # base_link's errors, from the car's GPS/IMU clock, lens and JPEG
        common["car"] = view.car.name
    if args.no_odometry:
        common["odometry"] = False
    if render is not None:
        common["render"] = {"size": list(size), "every": args.render_every,
                            "denominator": "ground-truth pixels of static classes a map can hold (sky left out); "
                                           "holes count as wrong"}
    if table:
        if not args.json:
            print(_pose_table(rows, common))
        result = {**common, "rows": rows}
    else:
        result = {**common, **rows[0]}
        if args.method == ["kalman"]:
            result.update(accel_sigma=kalman.accel_sigma, angular_accel_sigma=kalman.angular_accel_sigma)
    print(json.dumps(result))
    return 0


def _pose_rows(args: argparse.Namespace, methods, rounds: list, render, view) -> list[dict]:
    """One row per --method (those without weights skipped and named under 'all'), printed as they come."""
    from ..core.evaluation.protocol import ALIGN_METHODS, ALIGN_RESULTS_OF, alignment_summary, evaluate_poses

    rows = []
    for method in list(POSE_METHODS) if "all" in args.method else list(dict.fromkeys(args.method)):
        missing = [w for w in methods.weight_files(method) if not w.is_file()]
        if missing and "all" in args.method:
            print(f"{method}: skipped, no weights {missing[0]} (make them with `make train`)", file=sys.stderr)
            continue
        summary = evaluate_poses(rounds, methods(method), args.simulations, args.seed, render=render, view=view)
        row = {"method": method, **{k: round(v, 4) for k, v in summary.items()}}
        if method in ALIGN_METHODS:
            row["alignment"] = alignment_summary(methods.alignments.get(ALIGN_RESULTS_OF.get(method, method), []))
        rows.append(row)
        if not args.json:
            print(_pose_row_line(row), flush=True)
    return rows


def _pose_row_line(row: dict) -> str:
    line = (f"{row['method']}: median translation {row['median_translation_m']:.3f} +- "
            f"{row['median_translation_m_sd']:.3f} m, median rotation {row['median_rotation_deg']:.3f} +- "
            f"{row['median_rotation_deg_sd']:.3f} deg")
    if "render_pixel_accuracy" in row:
        line += (f"; render pixel accuracy {row['render_pixel_accuracy']:.1%} +- "
                 f"{row['render_pixel_accuracy_sd']:.1%}")
    if "nees_translation" in row:
        line += f"; NEES translation {row['nees_translation']:.2f}, rotation {row['nees_rotation']:.2f}"
    if row.get("alignment"):
        a = row["alignment"]
        line += f"; aligned {a['converged']:.1%} of frames, {a['ms_median']:.0f} ms a frame ({a['modes']})"
    if "turning_median_rotation_deg" in row:
        line += (f"; on turns (true yaw rate over 10 deg/s, {row['turning_frames']} frames) rotation median "
                 f"{row['turning_median_rotation_deg']:.3f}, p95 {row['turning_p95_rotation_deg']:.3f} deg")
    if "straight_median_rotation_deg" in row:
        line += (f", straight median {row['straight_median_rotation_deg']:.3f}, "
                 f"p95 {row['straight_p95_rotation_deg']:.3f} deg")
    return line


def _pose_table(rows: list[dict], common: dict) -> str:
    """Rows like the paper's Table 1 (its Zpark figures for reference: noisy 3.45 m / 7.87 deg / 54 %,
    CNN-RNN 1.005 m / 0.719 deg / 73 %)."""
    head = f"{'method':20s} {'trans. (m)':>17s} {'rot. (deg)':>17s} {'pixel acc.':>15s} {'NEES t / r':>13s}"
    lines = [f"Table 1 on {common['dataset']} ({common['split']}: {common['frames']} frames, "
             f"{common['simulations']} simulations from seed {common['seed']}; mean +- S.D.)"
             + (f"\nas car {common['car']} records it: base_link's errors" if "car" in common else ""),
             head, "-" * len(head)]
    for r in rows:
        acc = (f"{100 * r['render_pixel_accuracy']:6.1f} +- {100 * r['render_pixel_accuracy_sd']:4.1f}"
               if "render_pixel_accuracy" in r else "")
        nees = f"{r['nees_translation']:5.2f} / {r['nees_rotation']:5.2f}" if "nees_translation" in r else ""
        lines.append(f"{r['method']:20s} {r['median_translation_m']:8.3f} +- {r['median_translation_m_sd']:5.3f} "
                     f"{r['median_rotation_deg']:8.3f} +- {r['median_rotation_deg_sd']:5.3f} {acc:>15s} {nees:>13s}")
    return "\n".join(lines)


def cmd_eval_seg(args: argparse.Namespace) -> int:
    from ..core.datasets.format import Dataset, DatasetError
    from ..core.evaluation.protocol import SEG_PRIOR_POSES, SEG_WEIGHT_FILES, PoseMethods, SegEvaluation
    from ..core.localization.inference import Segmenter
    from ..core.map.map_store import load_map
    from ..core.weights import SHIPPED_WEIGHTS, WeightsError

    if args.simulations < 1:
        print("error: --simulations must be >= 1", file=sys.stderr)
        return 2
    try:
        ds = Dataset.load(args.dataset)
    except DatasetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    folder = Path(args.weights or SHIPPED_WEIGHTS)
    device = checked_device(args)
    if device is None:
        return 2
    methods = PoseMethods(ds, load_map(ds.map_path), args.weights, args.threads, device=device)
    wanted = list(SEG_METHODS) if args.method == "all" else [args.method]
    evaluation, rows = None, []
    try:
        for method in wanted:
            needs = [folder / SEG_WEIGHT_FILES[method]] if method in SEG_WEIGHT_FILES else []
            pose_source = SEG_PRIOR_POSES[method]
            if pose_source not in (None, "gt"):
                needs += methods.weight_files(pose_source)
            missing = [w for w in needs if not w.is_file()]
            if missing:
                print(f"{method}: {'skipped, ' if args.method == 'all' else ''}no weights {missing[0]} "
                      f"(make them with `make train`)", file=sys.stderr)
                if args.method == "all":
                    continue
                return 2
            try:
                segmenter = Segmenter(needs[0], args.threads, device) if method in SEG_WEIGHT_FILES else None
            except WeightsError as e:
                print(f"error: {e}", file=sys.stderr)
                return 2
            size = segmenter.input_size if segmenter else REFINED_LABEL_MAP_SIZE
            if evaluation is None or evaluation.size != size:
                evaluation = SegEvaluation(ds, ds.split(args.split), methods, size, args.every)
            summary = evaluation.run(method, segmenter.segment if segmenter else None, args.simulations, args.seed)
            row = {"method": method, **{k: round(v, 2) if isinstance(v, float) else v for k, v in summary.items()},
                   "ms_per_frame": _network_ms(segmenter, evaluation) if segmenter else None}
            rows.append(row)
            if not args.json:
                print(_seg_row_line(row), flush=True)
    finally:
        methods.release()
    if not rows:
        print("error: no row has weights (make them with `make train`)", file=sys.stderr)
        return 2
    common = {"eval": "seg", "dataset": str(args.dataset), "split": args.split,
              "frames": len(evaluation.images), "every": args.every, "simulations": args.simulations,
              "seed": args.seed, "threads": args.threads, "device": device}
    if not args.json:
        print(_seg_table(rows, common))
    print(json.dumps({**common, "rows": rows} if args.method == "all" else {**common, **rows[0]}))
    return 0


def _network_ms(segmenter, evaluation, repeats: int = 15) -> float:
    """Median time of the network alone on one frame (the segmenter's preprocessing and argmax included)."""
    import time

    import numpy as np

    image, prior = evaluation.images[:1], evaluation.truth[:1]
    times = []
    for _ in range(repeats + 2):
        t0 = time.perf_counter()
        segmenter.segment(image, prior)
        times.append(time.perf_counter() - t0)
    return round(1000 * float(np.median(times[2:])), 2)


def _seg_row_line(row: dict) -> str:
    sd = f" +- {row['miou_sd']:.2f}" if row["simulations"] > 1 else ""
    ms = f", {row['ms_per_frame']:.1f} ms" if row["ms_per_frame"] is not None else ""
    return (f"{row['method']}: mIoU {row['miou']:.2f}{sd}, pixel accuracy {row['pix_acc']:.2f}, mean class "
            f"accuracy {row['mean_acc']:.2f}{ms}")


def _short(name: str) -> str:
    """A class name in 7 characters: 'traffic-light' -> 't-light', 'building' -> 'buildin'."""
    *first, last = name.split("-")
    return ("".join(w[0] for w in first) + "-" + last if first else last)[:7]


def _seg_table(rows: list[dict], common: dict) -> str:
    """Rows like the paper's Table 2, classes as columns (IoU, percent)."""
    classes = list(dict.fromkeys(c for r in rows for c in r["per_class"]))
    head = (f"{'method':16s} {'mIoU':>14s} {'pix.':>6s} {'mean':>6s} {'ms':>6s} "
            + " ".join(f"{_short(c):>7s}" for c in classes))
    lines = [f"Table 2 on {common['dataset']} ({common['split']}: {common['frames']} frames, every "
             f"{common['every']}; noisy-pose rows over {common['simulations']} simulations from seed "
             f"{common['seed']}; IoU %)", head, "-" * len(head)]
    for r in rows:
        miou = f"{r['miou']:6.2f} +- {r['miou_sd']:4.2f}" if r["simulations"] > 1 else f"{r['miou']:6.2f}"
        ms = f"{r['ms_per_frame']:6.1f}" if r["ms_per_frame"] is not None else f"{'-':>6s}"
        lines.append(f"{r['method']:16s} {miou:>14s} {r['pix_acc']:6.2f} {r['mean_acc']:6.2f} {ms} "
                     + " ".join(f"{r['per_class'].get(c, 0.0):7.1f}" for c in classes))
    return "\n".join(lines)
