"""Training the segment CNN (paper Sec. 4.2: the image, with or without the label map rendered at a prior's
poses, in; the per-pixel classes out, under segmentation_loss) and its LR-ASPP baseline: the cached frames and
priors, the crops, the validation frames and their scores, the sidecar. `dels3d train segnet` and `train
lraspp` only parse into a SegCNNRecipe."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ...camera import COARSE_LABEL_MAP_SIZE, REFINED_LABEL_MAP_SIZE
from ...datasets.format import Dataset
from ...devices import model_device, on_device
from ...evaluation.metrics import confusion, segmentation_scores
from ...map.map_store import load_map
from ...models.lraspp import LRASPP, LRASPPConfig
from ...models.segnet import SegCNN, SegCNNConfig
from ...noise import GpsImuNoise
from ...provenance import file_digest, git_commit
from ...render.renderer import renderer_for_map
from ...weights import init_from_narrower
from ..loop import TrainConfig, TrainedModel, built_and_saved, train
from ..losses import segmentation_loss
from ..samples import PhotometricAugment, collate
from ..seg_frames import SegFrames
from . import SEGNET_PRIORS

# the localization rows (core/evaluation/protocol.POSE_METHODS) whose poses a prior is rendered at: the nodes' defaults
PRIOR_POSE_METHODS = {"pose-cnn": "cnn_w_semantic_it2", "pose-rnn": "cnn_rnn_it2"}
PRIOR_NOISE_SEED = 1000          # training draws noise from seeds the evaluation (0..9) never uses
VALIDATION_EVERY = 10            # every 10th frame validates, whole


@dataclass(frozen=True)
class SegCNNRecipe:
    dataset: Path
    out: Path | None = None                   # None: data/train/<stem>
    model: str = "segnet"                     # segnet, or lraspp (the baseline, image only)
    prior: str = "none"                       # none, gt, pose-cnn, pose-rnn (SEGNET_PRIORS)
    init: Path | None = Path("data/train/segnet/segnet.safetensors")   # with a prior: the image-only weights
    weights: Path | None = None               # pose-cnn / pose-rnn: the localization's folder (None: the package's)
    simulations: int = 2                      # pose-cnn / pose-rnn: noise simulations, a prior each
    size: tuple[int, int] = REFINED_LABEL_MAP_SIZE
    crop: tuple[int, int] = COARSE_LABEL_MAP_SIZE
    batch_size: int = 8
    train: TrainConfig = field(default_factory=TrainConfig)
    show_progress: bool = True
    command: str = ""

    def check(self) -> Dataset:
        """The dataset; ValueError (or DatasetError) naming what does not fit."""
        if self.model not in ("segnet", "lraspp") or self.prior not in SEGNET_PRIORS:
            raise ValueError(f"model {self.model!r} with prior {self.prior!r} (known: segnet with "
                             f"{', '.join(SEGNET_PRIORS)}; lraspp with none)")
        if self.model == "lraspp" and self.prior != "none":
            raise ValueError("lraspp segments the image alone: prior none")
        ds = Dataset.load(self.dataset)
        if self.batch_size < 1 or self.crop[0] > self.size[0] or self.crop[1] > self.size[1]:
            raise ValueError(f"--batch-size must be >= 1 and --crop {self.crop} fit in --size {self.size}")
        if self.prior in PRIOR_POSE_METHODS and self.simulations < 1:
            raise ValueError("--simulations must be >= 1")
        return ds

    @property
    def stem(self) -> str:
        return SEGNET_PRIORS[self.prior] if self.model == "segnet" else "lraspp"


def train_segnet(recipe: SegCNNRecipe) -> TrainedModel:
    """The best weights on the validation frames and their sidecar (WeightsError: an --init or localization that
    does not load)."""
    ds, t0 = recipe.check(), time.monotonic()
    torch.manual_seed(recipe.train.seed)       # the initial weights too: every process and rerun starts alike
    if recipe.model == "segnet":
        model_config = SegCNNConfig(with_prior=recipe.prior != "none")
        model = SegCNN(model_config)
        fresh = init_from_narrower(model, recipe.init) if recipe.prior != "none" else []
    else:
        model_config = LRASPPConfig()
        model, fresh = LRASPP(model_config), []
    out = recipe.out or Path("data/train") / recipe.stem
    out.mkdir(parents=True, exist_ok=True)
    frames = seg_frames(recipe, ds, out / f"frames_{recipe.size[0]}x{recipe.size[1]}.npz")
    augment, size = PhotometricAugment(), recipe.batch_size
    val_ids = np.arange(0, len(frames), VALIDATION_EVERY)
    train_ids = np.setdiff1d(np.arange(len(frames)), val_ids)
    val_batches = [collate([frames.draw(int(i), None) for i in val_ids[k:k + size]])
                   for k in range(0, len(val_ids), size)]

    def batch_at(step: int) -> dict:
        rng = np.random.default_rng([recipe.train.seed, 0, step])
        return collate([frames.draw(int(i), rng, recipe.crop, augment) for i in rng.choice(train_ids, size)])

    def loss_of(m, batch) -> torch.Tensor:
        scores, intermediate = _forward(m, batch)
        return segmentation_loss(scores, batch["labels"], intermediate)

    def validate(m) -> float:
        on = lambda b: on_device(b, model_device(m))         # noqa: E731
        return float(np.mean([segmentation_loss(_forward(m, on(b))[0], on(b)["labels"]).item() for b in val_batches]))

    result, best = train(model, batch_at, loss_of, validate, recipe.train, out / "checkpoint.pt",
                         show_progress=recipe.show_progress)
    model.load_state_dict(best)
    scores = _validation_scores(model.eval(), val_batches)
    figures = {"validation_loss": round(result.best_validation, 4), "validation_miou": scores["mean_iou"]}
    sidecar = {"model": recipe.model, "prior": recipe.prior, "config": vars(model_config),
               "input_size": list(recipe.size), "crop": list(recipe.crop), "frames_source": frames.source,
               "initialised_from": str(recipe.init) if fresh else None, "fresh_tensors": fresh,
               "command": recipe.command, "dataset": str(recipe.dataset), "seed": recipe.train.seed,
               "commit": git_commit(), "steps": result.step, "best_step": result.best_step,
               "validation_loss": figures["validation_loss"], "validation_scores_percent": scores,
               "history": [list(h) for h in result.history], "train_frames": int(len(train_ids)),
               "validation_frames": int(len(val_ids)),
               "steps_this_run": result.steps_this_run, "seconds_this_run": round(time.monotonic() - t0, 1)}
    return TrainedModel(recipe.stem, out / f"{recipe.stem}.safetensors", best, sidecar, figures, result)


def _forward(m, batch) -> tuple[torch.Tensor, list]:
    out = m(batch["image"], batch.get("prior"))
    return out if isinstance(out, tuple) else (out, [])


def _validation_scores(model, val_batches: list[dict]) -> dict:
    """Pixel accuracy, mean class accuracy and mean IoU (percent) over the validation frames' labelled pixels."""
    conf = np.zeros((256, 256), np.int64)
    with torch.no_grad():
        for b in val_batches:
            pred = _forward(model, b)[0][:, 1:].argmax(1) + 1
            conf += confusion(pred.numpy(), b["labels"].numpy(), b["labels"].numpy() > 0)
    return {k: round(100 * v, 2) for k, v in segmentation_scores(conf).items()}


def seg_frames(recipe: SegCNNRecipe, ds: Dataset, cache: Path) -> SegFrames:
    """The train frames at recipe.size with their priors, cached in `cache` (remade when something else made it)."""
    from ...evaluation.protocol import PoseMethods

    source, methods = recipe.prior, None
    if recipe.prior in PRIOR_POSE_METHODS:
        method = PRIOR_POSE_METHODS[recipe.prior]
        methods = PoseMethods(ds, None, recipe.weights, recipe.train.threads)
        source = f"{method} {' '.join(file_digest(f) for f in methods.weight_files(method))} x{recipe.simulations}"
    if cache.is_file():
        frames = SegFrames.load(cache)
        if frames.source == source:
            return frames
        print(f"{cache}: made by {frames.source!r}: rendering again", file=sys.stderr)
    smap = load_map(ds.map_path) if recipe.prior != "none" else None
    renderer = renderer_for_map(smap) if smap else None
    camera = ds.camera.scaled(*recipe.size)
    prior_poses, sims = None, 0
    if recipe.prior == "gt":
        prior_poses, sims = (lambda r, k: r.poses), 1
    elif methods is not None:
        methods.smap = smap
        estimate, noise = methods(PRIOR_POSE_METHODS[recipe.prior]), GpsImuNoise()

        def prior_poses(r, k):
            rng = np.random.default_rng([PRIOR_NOISE_SEED, recipe.train.seed, k])
            return [p[0] if isinstance(p, tuple) else p for p in estimate(r, [noise.perturb(q, rng) for q in r.poses])]
        sims = recipe.simulations
    rounds = ds.split("train")
    return built_and_saved(
        lambda progress: SegFrames.build(ds, rounds, recipe.size, source, prior_poses, sims,
                                         lambda p: renderer.render(p, camera, lod_pixels=8.0).labels, progress),
        len(rounds), f"frames and priors ({source})", "round", recipe.show_progress,
        renderer.release if renderer else None, cache)
