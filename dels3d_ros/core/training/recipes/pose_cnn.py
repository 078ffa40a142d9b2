"""Training the pose CNN (paper Sec. 4.1: the camera image and the label map at a noisy pose in, the correction
out, under the geometric projection loss of Eq. 3, core/training/losses) and the PoseNet baseline (the image alone, the
absolute pose): the validation split, the batches, the losses and the provenance sidecar. `dels3d train
pose-cnn` only parses into a PoseCNNRecipe."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from ...camera import COARSE_LABEL_MAP_SIZE
from ...datasets.format import Dataset
from ...devices import model_device, on_device
from ...models import pose_cnn_architecture
from ...models.pose_cnn import PoseCNNConfig
from ...models.rigid import IDENTITY_QUATERNION, apply_correction
from ...provenance import file_digest, git_commit
from ...weights import load_weights
from ..loop import TrainConfig, TrainedModel, TrainResult, is_main_process, train
from ..losses import absolute_pose_loss, pose_cnn_loss, projection_loss
from ..prefetch import Prefetched
from ..samples import (
    CameraJitter,
    PhotometricAugment,
    PoseBatchSource,
    PoseSampleConfig,
    SampleMix,
    cache_name,
    collate,
    open_pose_samples,
    pose_batch_at,
    turn_weighted,
)
from . import POSE_CNN_VARIANTS


@dataclass(frozen=True)
class PoseCNNRecipe:
    datasets: tuple[Path, ...]
    out: Path | None = None                            # None: data/train/<stem>
    variant: str = "semantic"
    architecture: str = "regression"
    size: tuple[int, int] = COARSE_LABEL_MAP_SIZE
    camera_jitter: tuple[float, float, float] = (0.0, 0.0, 0.0)   # yaw, pitch, roll, degrees
    camera_jitter_share: float = 1.0
    turn_fraction: float = 0.0
    batch_size: int = 8
    workers: int = 0                                   # batch-making processes (0: in this one)
    init: Path | None = None                           # weights to start from
    train: TrainConfig = field(default_factory=TrainConfig)
    show_progress: bool = True
    command: str = ""                                  # the command line, for the sidecar

    def check(self) -> None:
        """ValueError naming what does not fit; the datasets are loaded (DatasetError)."""
        for d in self.datasets:
            Dataset.load(d)
        if self.variant not in POSE_CNN_VARIANTS:
            raise ValueError(f"variant {self.variant!r} (known: {', '.join(sorted(POSE_CNN_VARIANTS))})")
        if self.variant == "posenet" and len(self.datasets) > 1:
            raise ValueError("posenet regresses the pose in one map: give it one dataset")
        if self.variant == "posenet" and self.architecture != "regression":
            raise ValueError("posenet has no label map to correlate with: --architecture regression")
        if min(self.camera_jitter) < 0 or not 0 <= self.turn_fraction < 1 or not 0 <= self.camera_jitter_share <= 1:
            raise ValueError(f"--camera-jitter must be >= 0, --camera-jitter-share in [0, 1] and --turn-fraction in "
                             f"[0, 1), got {list(self.camera_jitter)}, {self.camera_jitter_share} and "
                             f"{self.turn_fraction}")
        if self.batch_size < 1:
            raise ValueError(f"--batch-size must be >= 1, got {self.batch_size}")

    @property
    def stem(self) -> str:
        return POSE_CNN_VARIANTS[self.variant][0] + ("_correlation" if self.architecture == "correlation" else "")


def train_pose_cnn(recipe: PoseCNNRecipe) -> TrainedModel:
    """The best weights on the validation split (every 10th frame) and their sidecar; DatasetError for a dataset
    that cannot be sampled, WeightsError for an --init that does not fit."""
    recipe.check()
    t0 = time.monotonic()
    samples_config = PoseSampleConfig(size=recipe.size, **POSE_CNN_VARIANTS[recipe.variant][1])
    out = recipe.out or Path("data/train") / recipe.stem
    out.mkdir(parents=True, exist_ok=True)
    caches = [out / cache_name("frames", d, f"_{recipe.size[0]}x{recipe.size[1]}") for d in recipe.datasets]
    jitter = CameraJitter(*recipe.camera_jitter, recipe.camera_jitter_share) if any(recipe.camera_jitter) else None
    # torchrun's other processes compute the same frames; rank 0 writes them (and the workers read them)
    opened = [open_pose_samples(d, c, samples_config, jitter, recipe.train.seed,
                                save=is_main_process() or recipe.workers)
              for d, c in zip(recipe.datasets, caches, strict=True)]
    samples, prefetch = SampleMix([part for part, _ in opened]), None
    try:
        val_ids = np.arange(0, len(samples), 10)
        train_ids = np.setdiff1d(np.arange(len(samples)), val_ids)
        turning = np.concatenate([t for _, t in opened])
        probabilities = turn_weighted(turning[train_ids], recipe.turn_fraction) if recipe.turn_fraction else None
        if recipe.variant == "posenet":
            batch_at, val_batches, loss_of, extra = _posenet(recipe, samples.parts[0].frames, train_ids, val_ids)
        else:
            extra, loss_of = {}, _correction_loss
            val_batches = _validation_batches(recipe, samples, val_ids)
            if recipe.workers:
                p = None if probabilities is None else tuple(probabilities.tolist())
                prefetch = Prefetched(PoseBatchSource(tuple(recipe.datasets), tuple(caches), samples_config,
                                                      tuple(train_ids.tolist()), recipe.batch_size, recipe.train.seed,
                                                      p, jitter), recipe.train.steps, recipe.workers)
                batch_at = prefetch
            else:
                batch_at = partial(pose_batch_at, samples, train_ids, recipe.batch_size, recipe.train.seed,
                                   probabilities=probabilities)

        def validate(model) -> float:
            return float(np.mean([loss_of(model, on_device(b, model_device(model))).item() for b in val_batches]))

        config_cls, model_cls = pose_cnn_architecture(recipe.architecture)
        model_config = PoseCNNConfig(with_labels=False) if recipe.variant == "posenet" else config_cls()
        torch.manual_seed(recipe.train.seed)       # the initial weights too: every process and rerun starts alike
        model = model_cls(model_config)
        if recipe.init:
            load_weights(model, recipe.init)
        result, best = train(model, batch_at, loss_of, validate, recipe.train, out / "checkpoint.pt",
                             show_progress=recipe.show_progress)
        model.load_state_dict(best)
        figures = {"validation_loss": round(result.best_validation, 4)}
        if recipe.variant != "posenet":
            with torch.no_grad():
                figures["validation_projection_loss_px"] = round(float(np.mean(
                    [_correction_loss(model.eval(), b, projection_loss).item() for b in val_batches])), 4)
    finally:
        if prefetch is not None:
            prefetch.close()
        samples.release()
    sidecar = _sidecar(recipe, model_config, samples_config, extra, result, figures, len(train_ids), len(val_ids),
                       time.monotonic() - t0)
    return TrainedModel(recipe.stem, out / f"{recipe.stem}.safetensors", best, sidecar, figures, result)


def _correction_loss(model, batch: dict, loss=pose_cnn_loss) -> torch.Tensor:
    """Eq. 3 (or another loss of the same arguments) of the corrected poses: T_coarse composed with the output."""
    r, t = apply_correction(batch["coarse_r"], batch["coarse_t"], model(batch["image"], batch["labels"]))
    return loss(batch["points"], batch["weights"], r, t, batch["truth_r"], batch["truth_t"], batch["k"])


def _validation_batches(recipe: PoseCNNRecipe, samples: SampleMix, val_ids: np.ndarray) -> list[dict]:
    """Fixed noise for validation, so its figure compares between checkpoints."""
    seed, size = recipe.train.seed, recipe.batch_size
    return [collate([samples.draw(int(i), np.random.default_rng([seed, 1, int(i)]), augment=False)
                     for i in val_ids[k:k + size]]) for k in range(0, len(val_ids), size)]


def _posenet(recipe: PoseCNNRecipe, frames, train_ids: np.ndarray, val_ids: np.ndarray):
    """(batch_at, validation batches, loss, sidecar extra) of PoseNet: the pose in the map regressed from the image,
    positions relative to the train drives' centre."""
    center = frames.poses[train_ids, :3, 3].mean(0)
    augment, seed, size = PhotometricAugment(), recipe.train.seed, recipe.batch_size

    def batch(ids, rng) -> dict:
        images = [augment(frames.images[i], rng) if rng is not None else frames.images[i] / 255.0 for i in ids]
        quats = Rotation.from_matrix(frames.poses[ids, :3, :3]).as_quat()
        return {"image": torch.tensor(np.stack(images), dtype=torch.float32).permute(0, 3, 1, 2),
                "q": torch.tensor(quats, dtype=torch.float32),
                "t": torch.tensor(frames.poses[ids, :3, 3] - center, dtype=torch.float32)}

    def batch_at(step: int) -> dict:
        rng = np.random.default_rng([seed, 0, step])
        return batch(rng.choice(train_ids, size), rng)

    def loss_of(model, b: dict) -> torch.Tensor:
        out = model(b["image"])
        return absolute_pose_loss(out[:, :4] + out.new_tensor(IDENTITY_QUATERNION), out[:, 4:], b["q"], b["t"])

    val_batches = [batch(val_ids[k:k + size], None) for k in range(0, len(val_ids), size)]
    return batch_at, val_batches, loss_of, {"frame": {"center": [round(float(v), 4) for v in center], "scale_m": 1.0}}


def _sidecar(recipe: PoseCNNRecipe, model_config, samples_config, extra: dict, result: TrainResult, figures: dict,
             train_frames: int, validation_frames: int, seconds: float) -> dict:
    """How the weights were made: the recipe, the code's commit, the figures and the training's history."""
    return {"model": "pose_cnn", "variant": recipe.variant, "architecture": recipe.architecture,
            "config": vars(model_config), **extra, "input_size": list(recipe.size), "samples": vars(samples_config),
            "camera_jitter_deg": list(recipe.camera_jitter), "camera_jitter_share": recipe.camera_jitter_share,
            "turn_fraction": recipe.turn_fraction,
            **({"init": f"{recipe.init} ({file_digest(recipe.init)})"} if recipe.init else {}),
            "command": recipe.command, "dataset": ", ".join(map(str, recipe.datasets)), "seed": recipe.train.seed,
            "commit": git_commit(), "steps": result.step, "best_step": result.best_step, **figures,
            "history": [list(h) for h in result.history], "train_frames": int(train_frames),
            "validation_frames": int(validation_frames),
            "steps_this_run": result.steps_this_run, "seconds_this_run": round(seconds, 1)}
