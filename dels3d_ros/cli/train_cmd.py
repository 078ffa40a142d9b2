"""`dels3d train ...`: the networks, trained with the one loop (core/training/loop.py) on a dataset's train rounds."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..core.camera import COARSE_LABEL_MAP_SIZE, REFINED_LABEL_MAP_SIZE
from ..core.models import POSE_CNN_ARCHITECTURES
from ..core.training.recipes import CALIBRATED_CHAINS, POSE_CNN_VARIANTS, POSE_GRU_VARIANTS, SEGNET_PRIORS
from .options import add_device_argument, parse_size, size_text


def add_parser(sub) -> None:
    from . import train_chain

    p = sub.add_parser("train", help="train a network on a dataset's train rounds")
    tsub = p.add_subparsers(dest="train_command", required=True, metavar="MODEL")
    for add in (_add_pose_cnn, _add_pose_gru, _add_segnet, _add_lraspp, _add_calibrate, _add_ship,
                train_chain.add_parser):
        add(tsub)


def _add_pose_cnn(tsub) -> None:
    c = tsub.add_parser("pose-cnn", help="the pose CNN with the geometric projection loss",
                        description="Train the pose CNN on the train rounds (every 10th frame held out for "
                                    "validation): GPS/IMU noise drawn fresh for every sample, the label map rendered "
                                    "at the noisy pose moved onto the road, the class-weighted projection loss, "
                                    "NAdam. Resumes from OUT/checkpoint.pt when it is there; the best weights by "
                                    "validation go to OUT/pose_cnn.safetensors with a JSON sidecar.")
    c.add_argument("dataset", type=Path, nargs="+",
                   help="one dataset or several (many towns): their train rounds are pooled, each on its own map")
    c.add_argument("--variant", choices=sorted(POSE_CNN_VARIANTS), default="semantic",
                   help="semantic: the label map rendered at the road-rectified pose, class-weighted loss "
                        "(the paper's 'Pose CNN w semantic'); no-semantic: no road prior, every map point "
                        "weighs 1; posenet: the absolute pose from the image alone, same backbone, PoseNet's "
                        "loss (default %(default)s)")
    c.add_argument("--architecture", choices=POSE_CNN_ARCHITECTURES, default="regression",
                   help="regression: the paper's stages of filter pairs, pooled, regressed; correlation: image and "
                        "label features compared through cost volumes at 1/8 and 1/4, as CMRNet (default "
                        "%(default)s)")
    c.add_argument("--out", type=Path, default=None, help="default data/train/<model>")
    c.add_argument("--size", default=size_text(COARSE_LABEL_MAP_SIZE),
                   help="network input WxH (default %(default)s: 304x256 misses the 20 ms budget on 2 cores "
                        "and trains 4x fewer samples per hour)")
    c.add_argument("--init", type=Path, default=None,
                   help="start from these weights (of the same architecture) instead of a fresh init, e.g. to "
                        "go on training the shipped ones with new sampling; a checkpoint in OUT still wins")
    c.add_argument("--camera-jitter", type=float, nargs=3, metavar=("YAW", "PITCH", "ROLL"), default=[0.0, 0.0, 0.0],
                   help="turn samples' cameras by up to these degrees, the image warped to match, so that true "
                        "headings leave the street axis (e.g. 8 3 3; default off: the shipped CNN was trained "
                        "without, and with it the straight frames lost more than the turns gained, README)")
    c.add_argument("--camera-jitter-share", type=float, default=0.5,
                   help="share of the samples whose camera is turned (default %(default)s)")
    c.add_argument("--turn-fraction", type=float, default=0.0,
                   help="share of samples drawn from turning frames (true yaw rate over 10 deg/s, about 10 %% of a "
                        "drive), e.g. 0.25 (default 0: every frame alike)")
    c.add_argument("--workers", type=int, default=0,
                   help="processes rendering the training samples ahead of the training loop, each with its own "
                        "EGL context (the same batches as without; default 0: rendered in this process)")
    add_training_arguments(c, steps=5000, batch_size=8)
    c.set_defaults(func=cmd_train_pose_cnn)


def _add_pose_gru(tsub) -> None:
    g = tsub.add_parser("pose-gru", help="the pose GRU over sequences of pose CNN (or GPS/IMU) poses",
                        description="Train the pose GRU on whole train drives measured under fresh GPS/IMU noise: "
                                    "by the trained pose CNN (variant cnn; its poses are simulated once and "
                                    "cached in OUT) or by the noisy GPS/IMU alone (variant no-cnn, the paper's "
                                    "'Pose RNN w/o CNN') or by the alignment's tracker started from the pose CNN "
                                    "(variant align: the poses the pose_cnn node publishes with alignment on; the "
                                    "segment CNN segnet.safetensors beside --pose-cnn segments the images). "
                                    "Windows of --length frames; validation on simulations "
                                    "of their own. Resumes from OUT/checkpoint.pt.")
    g.add_argument("dataset", type=Path, nargs="+",
                   help="one dataset or several (many towns): each one's train drives measured on its own map")
    g.add_argument("--variant", choices=sorted(POSE_GRU_VARIANTS), default="cnn")
    g.add_argument("--pose-cnn", type=Path, default=Path("data/train/pose_cnn/pose_cnn.safetensors"),
                   help="the pose CNN weights that measure the drives (variant cnn; default %(default)s)")
    g.add_argument("--iterations", type=int, default=2,
                   help="pose CNN passes that measure the drives, as the pose_cnn node runs it (default %(default)s)")
    g.add_argument("--odometry", action="store_true",
                   help="also take the motion the car's odometry (wheel speed, gyro; /vehicle/twist) measured since "
                        "the previous frame, simulated around the truth; a quarter of the training windows go "
                        "without it, so the GRU also runs where a car has none")
    g.add_argument("--without-odometry", metavar="FILE", default=None,
                   help="with --odometry: a GRU weights file (trained without it) that will lie beside these "
                        "weights and answer on frames without odometry; recorded in the sidecar")
    g.add_argument("--out", type=Path, default=None, help="default data/train/<model>")
    g.add_argument("--name", default=None,
                   help="the weights' file name, without .safetensors (default: the variant's, e.g. pose_gru); "
                        "e.g. pose_gru_no_odometry for the GRU a --without-odometry names")
    g.add_argument("--sequence-cache", type=Path, default=None,
                   help="folder the measured drives are cached in (default OUT): GRUs trained on the same drives, "
                        "with and without odometry, can share one")
    g.add_argument("--simulations", type=int, default=12, help="noise simulations of the train drives")
    g.add_argument("--length", type=int, default=100, help="frames per training window (the paper's 100)")
    g.add_argument("--rotation-weight", type=float, default=40.0,
                   help="metres one radian of rotation error costs in the loss (default %(default)s)")
    add_training_arguments(g, steps=1500, batch_size=16)
    g.set_defaults(func=cmd_train_pose_gru)


def _add_segnet(tsub) -> None:
    s = tsub.add_parser("segnet", help="the segment CNN, from the image alone or with a rendered label prior",
                        description="Train the segment CNN on random crops of the train frames (every 10th frame "
                                    "held out for validation, whole). --prior none: the image alone; gt, pose-cnn, "
                                    "pose-rnn: with the label map rendered at the true pose, or at the poses the "
                                    "trained localization (its weights from --weights) finds under fresh GPS/IMU "
                                    "noise, fine-tuned from the --init weights as the paper does. Frames and "
                                    "priors are rendered once and cached in OUT; resumes from OUT/checkpoint.pt.")
    _segmentation_arguments(s)
    add_training_arguments(s, steps=3000, batch_size=8)
    s.add_argument("--prior", choices=list(SEGNET_PRIORS), default="none")
    s.add_argument("--init", type=Path, default=Path("data/train/segnet/segnet.safetensors"),
                   help="with a prior: the image-only weights to start from (default %(default)s)")
    s.add_argument("--weights", type=Path, default=None,
                   help="pose-cnn / pose-rnn: folder of the localization weights (default: the package's)")
    s.add_argument("--simulations", type=int, default=2,
                   help="pose-cnn / pose-rnn: noise simulations of the train drives, a prior each "
                        "(default %(default)s)")
    s.set_defaults(func=cmd_train_seg, model="segnet")


def _add_lraspp(tsub) -> None:
    lr = tsub.add_parser("lraspp", help="the LR-ASPP MobileNetV3-Large baseline, from the image alone",
                         description="Train the LR-ASPP MobileNetV3-Large baseline from scratch on the same crops "
                                     "and budget as the segment CNN (its image-only steps plus a fine-tune's).")
    _segmentation_arguments(lr)
    add_training_arguments(lr, steps=4500, batch_size=8)
    lr.set_defaults(func=cmd_train_seg, model="lraspp", prior="none", init=None, weights=None, simulations=0)


def _segmentation_arguments(p) -> None:
    p.add_argument("dataset", type=Path)
    p.add_argument("--out", type=Path, default=None, help="default data/train/<model>")
    p.add_argument("--size", default=size_text(REFINED_LABEL_MAP_SIZE),
                   help="network input WxH (default %(default)s: the refined label map's size, half the camera's)")
    p.add_argument("--crop", default=size_text(COARSE_LABEL_MAP_SIZE), help="training crops WxH (default %(default)s)")


def add_training_arguments(p, steps: int, batch_size: int) -> None:
    """The options every network's training takes: its budget, the optimiser's rate, seeding, where it runs."""
    p.add_argument("--steps", type=int, default=steps)
    p.add_argument("--batch-size", type=int, default=batch_size)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--validate-every", type=int, default=250)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=0, help="torch threads (default: every core)")
    add_device_argument(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_calibrate(tsub) -> None:
    cal = tsub.add_parser("calibrate", help="scale the pose GRU's variances to what towns it never saw say",
                          description="Run the chain (two pose CNN passes, then the GRU, as the nodes do) on the test "
                                      "rounds of towns held out from training, under the paper's noise, and scale "
                                      "the GRU's predicted variances (translation and rotation apart) so that their "
                                      "NEES there is 3: the CNN is biased in a town it never saw and its covariance "
                                      "cannot know it. Writes variance_scale, with how it was measured, into the "
                                      "GRU's sidecar (WEIGHTS/pose_gru.json); the poses do not change.")
    cal.add_argument("dataset", type=Path, nargs="+", help="towns neither network trained on")
    cal.add_argument("--weights", type=Path, required=True, help="folder holding pose_cnn and pose_gru")
    cal.add_argument("--gru", choices=sorted(CALIBRATED_CHAINS), default="pose_gru",
                     help="which GRU: pose_gru over the pose CNN's poses (default), pose_gru_align over the "
                          "alignment's (its chain: cnn_align_rnn, which also needs segnet in WEIGHTS)")
    cal.add_argument("--simulations", type=int, default=10)
    cal.add_argument("--split", default="test",
                     help="the rounds of each dataset it runs on (default %(default)s; the rounds must be held out "
                          "from training: another town's test rounds, or a dataset's own validation rounds)")
    cal.add_argument("--seed", type=int, default=0)
    cal.add_argument("--threads", type=int, default=0, help="torch threads (default: every core)")
    cal.set_defaults(func=cmd_train_calibrate)


def _add_ship(tsub) -> None:
    sh = tsub.add_parser("ship", help="copy trained weights into the package, float16, with their sidecars",
                         description="Copy each model's best weights from FROM/<model>/<model>.safetensors into TO "
                                     "(the folder the nodes and `dels3d eval` load by default), stored as float16 "
                                     "(the pose CNN is 14 MB in float32; the limit is 10 MB per model), the sidecar "
                                     "saying so. Models without weights in FROM are skipped and named.")
    sh.add_argument("--from", dest="source", type=Path, default=Path("data/train"))
    sh.add_argument("--to", type=Path, default=None, help="default: the package's weights folder")
    sh.add_argument("--models", nargs="+", default=list(PACKAGED_MODELS), choices=list(SHIPPED_MODELS),
                    help="default: %(default)s; the big baselines (pose_cnn_no_semantic, posenet, lraspp) are 6-7 MB "
                         "each and ship only on request, e.g. --models posenet --to DIR for `eval pose --weights DIR`")
    sh.set_defaults(func=cmd_train_ship)


# variant -> (weights file stem, the sample options that make it)
SHIPPED_MODELS = ("pose_cnn", "pose_cnn_correlation", "pose_cnn_no_semantic", "posenet", "pose_gru",
                  "pose_gru_no_odometry", "pose_gru_no_cnn", "segnet", "segnet_gt", "segnet_pose_cnn",
                  "segnet_pose_rnn", "lraspp", "pose_gru_align", "pose_gru_align_no_odometry")
# the package carries what the nodes run and the small baselines (the segment CNNs are 0.4 MB each); the
# 5-7 MB baselines (the other pose CNNs, LR-ASPP) stay in data/weights
PACKAGED_MODELS = ("pose_cnn", "pose_gru", "pose_gru_no_odometry", "pose_gru_no_cnn", "segnet", "segnet_gt",
                   "segnet_pose_cnn", "segnet_pose_rnn", "pose_gru_align", "pose_gru_align_no_odometry")
MAX_SHIPPED_BYTES = 10 * 2**20


def cmd_train_pose_cnn(args: argparse.Namespace) -> int:
    from ..core.training.recipes.pose_cnn import PoseCNNRecipe, train_pose_cnn

    return _train_and_write(train_pose_cnn, lambda: PoseCNNRecipe(
        tuple(args.dataset), args.out, args.variant, args.architecture, parse_size(args.size),
        tuple(args.camera_jitter), args.camera_jitter_share, args.turn_fraction, args.batch_size, args.workers,
        args.init, _train_config(args), not args.quiet, _command_line()), "--init")


def cmd_train_pose_gru(args: argparse.Namespace) -> int:
    from ..core.training.recipes.pose_gru import PoseGRURecipe, train_pose_gru

    return _train_and_write(train_pose_gru, lambda: PoseGRURecipe(
        tuple(args.dataset), args.out, args.name, args.variant, args.pose_cnn, args.iterations, args.odometry,
        args.without_odometry, args.sequence_cache, args.simulations, args.batch_size, args.length,
        args.rotation_weight, _train_config(args), not args.quiet, _command_line()))


def cmd_train_seg(args: argparse.Namespace) -> int:
    from ..core.training.recipes.segnet import SegCNNRecipe, train_segnet

    return _train_and_write(train_segnet, lambda: SegCNNRecipe(
        args.dataset, args.out, args.model, args.prior, args.init, args.weights, args.simulations,
        parse_size(args.size), parse_size(args.crop), args.batch_size, _train_config(args), not args.quiet,
        _command_line()))


def _train_config(args: argparse.Namespace):
    from ..core.training.loop import TrainConfig

    return TrainConfig(steps=args.steps, lr=args.lr, validate_every=args.validate_every, seed=args.seed,
                       threads=args.threads, device=args.device)


def _command_line() -> str:
    return " ".join(["dels3d", *sys.argv[1:]])


def _train_and_write(train, recipe, weights_option: str | None = None) -> int:
    """train(recipe()), the recipe made here so that its checks are reported alike; its weights and sidecar
    written (rank 0 of torchrun's), its figures printed as JSON. 2 with the reason for an input that does not fit
    (a WeightsError put down to `weights_option`)."""
    from ..core.datasets.format import DatasetError
    from ..core.training.loop import is_main_process
    from ..core.weights import WeightsError, save_weights

    try:
        trained = train(recipe())
    except (DatasetError, ValueError) as e:          # WeightsError too, a ValueError
        named = f"{weights_option}: " if weights_option and isinstance(e, WeightsError) else ""
        print(f"error: {named}{e}", file=sys.stderr)
        return 2
    if not is_main_process():          # torchrun's other processes: rank 0 writes
        return 0
    save_weights(trained.path, trained.state, trained.sidecar)
    print(json.dumps({"train": trained.stem, "out": str(trained.path), "steps": trained.result.step,
                      "best_step": trained.result.best_step, **trained.figures}))
    return 0


def cmd_train_calibrate(args: argparse.Namespace) -> int:
    from ..core.datasets.format import DatasetError
    from ..core.training.recipes.calibrate import CalibrationRecipe, calibrate_variances

    recipe = CalibrationRecipe(tuple(args.dataset), args.weights, args.gru, args.simulations, args.split, args.seed,
                               args.threads, _command_line())
    try:
        side = calibrate_variances(recipe, json.loads(recipe.sidecar_path.read_text()))
    except (OSError, json.JSONDecodeError, DatasetError, ValueError) as e:   # WeightsError too, a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    tmp = recipe.sidecar_path.with_suffix(".json.partial")
    tmp.write_text(json.dumps(side, indent=2))
    tmp.replace(recipe.sidecar_path)
    print(json.dumps({"calibrate": str(recipe.sidecar_path), **side["variance_scale"]}))
    return 0


def cmd_train_ship(args: argparse.Namespace) -> int:
    from safetensors.torch import load_file

    from ..core.weights import SHIPPED_WEIGHTS, compact_state, save_weights

    to = args.to or SHIPPED_WEIGHTS
    shipped = []
    for stem in args.models:
        src = args.source / stem / f"{stem}.safetensors"
        if not src.is_file():
            print(f"{stem}: skipped, no {src}", file=sys.stderr)
            continue
        state = compact_state(load_file(str(src)))
        side = json.loads(src.with_suffix(".json").read_text()) if src.with_suffix(".json").is_file() else {}
        side["stored_as"] = ("float16, matrices of 1 M+ weights int8 with a scale per row "
                             "(trained in float32; `dels3d train ship`)")
        save_weights(to / src.name, state, side)
        size = (to / src.name).stat().st_size
        if size > MAX_SHIPPED_BYTES:
            print(f"error: {to / src.name} is {size / 2**20:.1f} MiB, over the 10 MiB a shipped model may take",
                  file=sys.stderr)
            return 1
        shipped.append({"model": stem, "bytes": size})
    print(json.dumps({"ship": str(to), "models": shipped}))
    return 0
