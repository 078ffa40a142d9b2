"""`dels3d train segnet` and `dels3d train lraspp`: the segment CNN (with the label map rendered at a prior's
poses, or the image alone) and its baseline, trained with the one loop on a dataset's train rounds."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ..core.provenance import file_digest, git_commit
from .options import add_device_argument

# --prior -> the weights file stem (data/train/<stem>/<stem>.safetensors)
SEG_STEMS = {"none": "segnet", "gt": "segnet_gt", "pose-cnn": "segnet_pose_cnn", "pose-rnn": "segnet_pose_rnn"}
# the localization rows (core/evaluation.POSE_METHODS) whose poses a prior is rendered at: the nodes' defaults
PRIOR_POSE_METHODS = {"pose-cnn": "cnn_w_semantic_it2", "pose-rnn": "cnn_rnn_it2"}
PRIOR_NOISE_SEED = 1000          # training draws noise from seeds the evaluation (0..9) never uses


def _common(p, steps: int) -> None:
    p.add_argument("dataset", type=Path)
    p.add_argument("--out", type=Path, default=None, help="default data/train/<model>")
    p.add_argument("--steps", type=int, default=steps)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--size", default="304x256",
                   help="network input WxH (default %(default)s: the refined label map's size, half the camera's)")
    p.add_argument("--crop", default="152x128", help="training crops WxH (default %(default)s)")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--validate-every", type=int, default=250)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=0, help="torch threads (default: every core)")
    add_device_argument(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def add_parsers(tsub) -> None:
    s = tsub.add_parser("segnet", help="the segment CNN, from the image alone or with a rendered label prior",
                        description="Train the segment CNN on random crops of the train frames (every 10th frame "
                                    "held out for validation, whole). --prior none: the image alone; gt, pose-cnn, "
                                    "pose-rnn: with the label map rendered at the true pose, or at the poses the "
                                    "trained localization (its weights from --weights) finds under fresh GPS/IMU "
                                    "noise, fine-tuned from the --init weights as the paper does. Frames and "
                                    "priors are rendered once and cached in OUT; resumes from OUT/checkpoint.pt.")
    _common(s, 3000)
    s.add_argument("--prior", choices=list(SEG_STEMS), default="none")
    s.add_argument("--init", type=Path, default=Path("data/train/segnet/segnet.safetensors"),
                   help="with a prior: the image-only weights to start from (default %(default)s)")
    s.add_argument("--weights", type=Path, default=None,
                   help="pose-cnn / pose-rnn: folder of the localization weights (default: the package's)")
    s.add_argument("--simulations", type=int, default=2,
                   help="pose-cnn / pose-rnn: noise simulations of the train drives, a prior each "
                        "(default %(default)s)")
    s.set_defaults(func=cmd_train_seg, model="segnet")
    lr = tsub.add_parser("lraspp", help="the LR-ASPP MobileNetV3-Large baseline, from the image alone",
                         description="Train the LR-ASPP MobileNetV3-Large baseline from scratch on the same crops "
                                     "and budget as the segment CNN (its image-only steps plus a fine-tune's).")
    _common(lr, 4500)
    lr.set_defaults(func=cmd_train_seg, model="lraspp", prior="none", init=None, weights=None, simulations=0)


def _frames(args, ds, size, out: Path):
    """The cached frames and priors (rebuilt when made by something else)."""
    from tqdm import tqdm

    from ..core.datasets.segmentation import SegFrames
    from ..core.evaluation import PoseMethods
    from ..core.map_store import load_map
    from ..core.noise import GpsImuNoise
    from ..core.render import renderer_for_map
    from ..core.train import is_main_process

    rounds = ds.split("train")
    source = args.prior
    if args.prior in PRIOR_POSE_METHODS:
        method = PRIOR_POSE_METHODS[args.prior]
        methods = PoseMethods(ds, None, args.weights, args.threads)
        source = f"{method} {' '.join(file_digest(f) for f in methods.weight_files(method))} x{args.simulations}"
    cache = out / f"frames_{size[0]}x{size[1]}.npz"
    if cache.is_file():
        frames = SegFrames.load(cache)
        if frames.source == source:
            return frames
        print(f"{cache}: made by {frames.source!r}: rendering again", file=sys.stderr)
    smap = load_map(ds.map_path) if args.prior != "none" else None
    renderer = renderer_for_map(smap) if smap else None
    camera = ds.camera.scaled(*size)
    prior_poses, sims = None, 0
    if args.prior == "gt":
        prior_poses, sims = (lambda r, k: r.poses), 1
    elif args.prior in PRIOR_POSE_METHODS:
        import numpy as np

        methods.smap = smap
        estimate, noise = methods(PRIOR_POSE_METHODS[args.prior]), GpsImuNoise()

        def prior_poses(r, k):
            rng = np.random.default_rng([PRIOR_NOISE_SEED, args.seed, k])
            return [p[0] if isinstance(p, tuple) else p for p in estimate(r, [noise.perturb(q, rng) for q in r.poses])]
        sims = args.simulations
    try:
        with tqdm(total=len(rounds), desc=f"frames and priors ({source})", unit="round",
                  disable=None if not args.quiet else True) as bar:
            frames = SegFrames.build(ds, rounds, size, source, prior_poses, sims,
                                     lambda p: renderer.render(p, camera, lod_pixels=8.0).labels, bar.update)
    finally:
        if renderer:
            renderer.release()
    if is_main_process():     # torchrun's others computed the same: one writer
        frames.save(cache)
    return frames


def cmd_train_seg(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from ..core.datasets.format import Dataset, DatasetError
    from ..core.datasets.training import PhotometricAugment, collate
    from ..core.devices import model_device, on_device
    from ..core.losses import segmentation_loss
    from ..core.metrics import confusion, segmentation_scores
    from ..core.models.lraspp import LRASPP, LRASPPConfig
    from ..core.models.segnet import SegCNN, SegCNNConfig
    from ..core.train import TrainConfig, is_main_process, train
    from ..core.weights import WeightsError, init_from_narrower, save_weights
    from .render_cmd import parse_size

    try:
        ds = Dataset.load(args.dataset)
        size, crop = parse_size(args.size), parse_size(args.crop)
        config = TrainConfig(steps=args.steps, lr=args.lr, validate_every=args.validate_every, seed=args.seed,
                             threads=args.threads, device=args.device)
        if args.batch_size < 1 or crop[0] > size[0] or crop[1] > size[1]:
            raise ValueError(f"--batch-size must be >= 1 and --crop {args.crop} fit in --size {args.size}")
        if args.prior in PRIOR_POSE_METHODS and args.simulations < 1:
            raise ValueError("--simulations must be >= 1")
        torch.manual_seed(args.seed)       # the initial weights too: every process and rerun starts alike
        if args.model == "segnet":
            model_config = SegCNNConfig(with_prior=args.prior != "none")
            model = SegCNN(model_config)
            fresh = init_from_narrower(model, args.init) if args.prior != "none" else []
        else:
            model_config = LRASPPConfig()
            model, fresh = LRASPP(model_config), []
        t0 = time.monotonic()
        stem = SEG_STEMS[args.prior] if args.model == "segnet" else "lraspp"
        out = args.out or Path("data/train") / stem
        out.mkdir(parents=True, exist_ok=True)
        frames = _frames(args, ds, size, out)
    except (DatasetError, ValueError, WeightsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    augment = PhotometricAugment()
    val_ids = np.arange(0, len(frames), 10)
    train_ids = np.setdiff1d(np.arange(len(frames)), val_ids)
    val_batches = [collate([frames.draw(int(i), None) for i in val_ids[k:k + args.batch_size]])
                   for k in range(0, len(val_ids), args.batch_size)]

    def batch_at(step: int) -> dict:
        rng = np.random.default_rng([args.seed, 0, step])
        return collate([frames.draw(int(i), rng, crop, augment) for i in rng.choice(train_ids, args.batch_size)])

    def forward(m, batch):
        out = m(batch["image"], batch.get("prior"))
        return out if isinstance(out, tuple) else (out, [])

    def loss_of(m, batch) -> torch.Tensor:
        scores, intermediate = forward(m, batch)
        return segmentation_loss(scores, batch["labels"], intermediate)

    def validate(m) -> float:
        on = lambda b: on_device(b, model_device(m))         # noqa: E731
        return float(np.mean([segmentation_loss(forward(m, on(b))[0], on(b)["labels"]).item() for b in val_batches]))

    result, best = train(model, batch_at, loss_of, validate, config, out / "checkpoint.pt",
                         show_progress=not args.quiet)
    model.load_state_dict(best)
    model.eval()
    conf = np.zeros((256, 256), np.int64)
    with torch.no_grad():
        for b in val_batches:
            pred = forward(model, b)[0][:, 1:].argmax(1) + 1
            conf += confusion(pred.numpy(), b["labels"].numpy(), b["labels"].numpy() > 0)
    val = {k: round(100 * v, 2) for k, v in segmentation_scores(conf).items()}
    sidecar = {"model": args.model, "prior": args.prior, "config": vars(model_config), "input_size": list(size),
               "crop": list(crop), "frames_source": frames.source,
               "initialised_from": str(args.init) if fresh else None, "fresh_tensors": fresh,
               "command": " ".join(["dels3d", *sys.argv[1:]]), "dataset": str(args.dataset), "seed": args.seed,
               "commit": git_commit(), "steps": result.step, "best_step": result.best_step,
               "validation_loss": round(result.best_validation, 4), "validation_scores_percent": val,
               "history": [list(h) for h in result.history], "train_frames": int(len(train_ids)),
               "validation_frames": int(len(val_ids)), "seconds_this_run": round(time.monotonic() - t0, 1)}
    if not is_main_process():          # torchrun's other processes: rank 0 writes
        return 0
    save_weights(out / f"{stem}.safetensors", best, sidecar)
    print(json.dumps({"train": stem, "out": str(out / f"{stem}.safetensors"), "steps": result.step,
                      "best_step": result.best_step, "validation_loss": round(result.best_validation, 4),
                      "validation_miou": val["mean_iou"]}))
    return 0
