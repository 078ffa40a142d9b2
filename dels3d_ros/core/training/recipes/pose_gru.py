"""Training the pose GRU (paper Sec. 4.1's RNN: a drive's measured poses in, the smoothed poses and their
variances out, under pose_sequence_loss): the train drives measured under noise simulations (by the pose CNN,
the alignment track, or the GPS/IMU as it is; cached), the windows it learns from, the validation drives and
the sidecar. `dels3d train pose-gru` only parses into a PoseGRURecipe."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from ...datasets.format import Dataset
from ...devices import model_device, on_device
from ...geometry import Pose
from ...localization.inference import PoseCorrector, RenderAndCorrect
from ...map.map_store import load_map, road_prior
from ...models.pose_gru import PoseGRU, PoseGRUConfig
from ...noise import GpsImuNoise
from ...provenance import file_digest, git_commit
from ...render.renderer import renderer_for_map
from ..loop import TrainConfig, TrainedModel, built_and_saved, train
from ..losses import pose_sequence_loss
from ..samples import PoseSequences, cache_name
from . import POSE_GRU_VARIANTS

VALIDATION_SIMULATIONS = 2   # each town's last simulations validate
MAX_STRIDE = 4               # windows take every 1st to 4th frame
ODOMETRY_FREE_SHARE = 0.25   # of the windows, with odometry: without it
BAD_START_SHARE = 0.25       # with odometry, windows whose first measurement is GPS/IMU-grade (bad_starts)


@dataclass(frozen=True)
class PoseGRURecipe:
    datasets: tuple[Path, ...]
    out: Path | None = None                   # None: data/train/<stem>
    name: str | None = None                   # the weights' stem; None: the variant's
    variant: str = "cnn"                      # cnn, no-cnn (the GPS/IMU poses), align (the alignment track)
    pose_cnn: Path = Path("data/train/pose_cnn/pose_cnn.safetensors")
    iterations: int = 2                       # the pose CNN's passes that measure the drives
    odometry: bool = False
    without_odometry: str | None = None       # the GRU file beside it for frames without odometry (sidecar)
    sequence_cache: Path | None = None        # None: out
    simulations: int = 12
    batch_size: int = 16
    length: int = 100
    rotation_weight: float = 40.0             # metres a radian of rotation error costs
    train: TrainConfig = field(default_factory=TrainConfig)
    show_progress: bool = True
    command: str = ""

    def check(self) -> list[Dataset]:
        """The datasets; ValueError (or DatasetError) naming what does not fit."""
        if self.variant not in POSE_GRU_VARIANTS:
            raise ValueError(f"variant {self.variant!r} (known: {', '.join(sorted(POSE_GRU_VARIANTS))})")
        datasets = [Dataset.load(d) for d in self.datasets]
        if self.batch_size < 1 or self.length < 2 or self.simulations < 1 or self.iterations < 1:
            raise ValueError("--batch-size, --simulations and --iterations must be >= 1 and --length >= 2")
        for path, ds in zip(self.datasets, datasets, strict=True):
            rounds = [ds.rounds[n] for n in ds.split("train")]
            if not rounds or min(len(r.poses) for r in rounds) < self.length:
                raise ValueError(f"{path}: no train drive, or --length {self.length} is longer than the shortest")
        if self.variant == "align" and not self.segnet.is_file():
            raise ValueError(f"variant align segments with {self.segnet} (beside --pose-cnn), which is not there")
        return datasets

    @property
    def segnet(self) -> Path:
        return self.pose_cnn.parent / "segnet.safetensors"

    @property
    def source(self) -> str:
        """What measures the drives, as the sidecar and the sequence cache record it."""
        if self.variant == "align":
            return (f"alignment track from pose_cnn {file_digest(self.pose_cnn)} x2, segnet "
                    f"{file_digest(self.segnet)}")
        return f"pose_cnn {file_digest(self.pose_cnn)} x{self.iterations}" if self.variant == "cnn" else "gps_imu"


def train_pose_gru(recipe: PoseGRURecipe) -> TrainedModel:
    """The best weights on the validation drives and their sidecar (WeightsError: a --pose-cnn that does not
    load)."""
    datasets, t0 = recipe.check(), time.monotonic()
    corrector = PoseCorrector(recipe.pose_cnn, recipe.train.threads) if recipe.variant in ("cnn", "align") else None
    stem = recipe.name or POSE_GRU_VARIANTS[recipe.variant]
    out = recipe.out or Path("data/train") / stem
    out.mkdir(parents=True, exist_ok=True)
    if recipe.sequence_cache:
        recipe.sequence_cache.mkdir(parents=True, exist_ok=True)
    total, parts, val_ids = recipe.simulations + VALIDATION_SIMULATIONS, [], []
    for path, ds in zip(recipe.datasets, datasets, strict=True):
        part = measured_drives(ds, (recipe.sequence_cache or out) / cache_name("sequences", path), recipe, total,
                               corrector)
        start = sum(len(p) for p in parts)
        val_ids += range(start + len(part) - VALIDATION_SIMULATIONS * len(ds.split("train")), start + len(part))
        parts.append(part)
    seqs = PoseSequences.concat(parts)
    val_ids = np.array(val_ids)
    train_ids = np.setdiff1d(np.arange(len(seqs)), val_ids)
    val_batch = _stack([seqs.window(int(k), 0, int(np.diff(seqs.offsets)[val_ids].min())) for k in val_ids])

    def losses(model, batch):
        r, t, log_var, _ = model(batch["meas_r"], batch["meas_t"], batch["dt"], odometry=batch["odometry"])
        return pose_sequence_loss(r, t, log_var, batch["truth_r"], batch["truth_t"],
                                  metres_per_radian=recipe.rotation_weight)

    torch.manual_seed(recipe.train.seed)           # the initial weights too: every process and rerun starts alike
    model_config = PoseGRUConfig(odometry=recipe.odometry)
    result, best = train(PoseGRU(model_config), lambda step: _window_batch(recipe, seqs, train_ids, step),
                         lambda m, b: losses(m, b)[0],
                         lambda m: losses(m, on_device(val_batch, model_device(m)))[1].item(),
                         recipe.train, out / "checkpoint.pt", show_progress=recipe.show_progress)
    figures = {"validation_pose_loss": round(result.best_validation, 4)}
    sidecar = {"model": "pose_gru", "variant": recipe.variant, "config": vars(model_config),
               **({"without_odometry": recipe.without_odometry} if recipe.odometry and recipe.without_odometry
                  else {}),
               "measured_by": recipe.source, "rotation_weight_m_per_rad": recipe.rotation_weight,
               "command": recipe.command, "dataset": ", ".join(map(str, recipe.datasets)), "seed": recipe.train.seed,
               "commit": git_commit(), "steps": result.step, "best_step": result.best_step, **figures,
               "history": [list(h) for h in result.history], "train_drives": int(len(train_ids)),
               "validation_drives": int(len(val_ids)),
               "steps_this_run": result.steps_this_run, "seconds_this_run": round(time.monotonic() - t0, 1)}
    return TrainedModel(stem, out / f"{stem}.safetensors", best, sidecar, figures, result)


def _stack(windows: list[dict]) -> dict:
    return {k: torch.stack([w[k] for w in windows]) for k in windows[0]}


def _window_batch(recipe: PoseGRURecipe, seqs: PoseSequences, train_ids: np.ndarray, step: int) -> dict:
    """The step's windows: every few frames of a drive, too (a vehicle up to MAX_STRIDE times as fast, or as many
    times fewer frames a second, than the train drives); with odometry, some without it and some bad starts."""
    rng = np.random.default_rng([recipe.train.seed, 0, step])
    lengths = np.diff(seqs.offsets)
    ids = rng.choice(train_ids, recipe.batch_size)
    stride = int(rng.integers(1, MAX_STRIDE + 1))
    length = min(recipe.length, int(lengths[ids].min() - 1) // stride + 1)
    batch = _stack([seqs.window(int(k), int(rng.integers(0, lengths[k] - (length - 1) * stride)), length, stride)
                    for k in ids])
    if recipe.odometry:
        batch["odometry"][rng.random(len(ids)) < ODOMETRY_FREE_SHARE, :, 6] = 0.0
        bad_starts(batch, rng.random(len(ids)) < BAD_START_SHARE, rng)
    return batch


def bad_starts(batch: dict, which, rng) -> None:
    """The first measurement of the windows `which` replaced by a GPS/IMU-grade one (the truth with the paper's
    noise): a drive may start on a frame the pose CNN gets wrong, and the odometry would carry that start on
    unless the GRU has learnt to let the measurements after it pull it back."""
    for i in np.flatnonzero(which):
        truth = Pose.from_rotation(Rotation.from_matrix(batch["truth_r"][i, 0].double().numpy()),
                                   batch["truth_t"][i, 0].double().numpy())
        bad = GpsImuNoise().perturb(truth, rng)
        batch["meas_r"][i, 0] = torch.from_numpy(bad.rotation.as_matrix())
        batch["meas_t"][i, 0] = torch.from_numpy(bad.t)


def measured_drives(ds, cache: Path, recipe: PoseGRURecipe, total: int, corrector) -> PoseSequences:
    """A dataset's train drives measured under `total` noise simulations (cached in `cache`; remade when
    another source or count made it), by the pose CNN when `corrector`, else the noisy GPS/IMU poses as they are."""
    rounds, source = [ds.rounds[n] for n in ds.split("train")], recipe.source
    if cache.is_file():
        seqs = PoseSequences.load(cache)
        if seqs.source == source and len(seqs) == total * len(rounds):
            return seqs
        print(f"{cache}: made by {seqs.source!r}, {len(seqs)} drives: simulating again", file=sys.stderr)
    estimate = (lambda r, noisy: noisy)
    renderer = None
    if recipe.variant == "align":
        from ...evaluation.protocol import PoseMethods

        methods = PoseMethods(ds, load_map(ds.map_path), recipe.pose_cnn.parent, recipe.train.threads)
        renderer = methods            # released below, as a renderer
        estimate = (lambda r, noisy: [p for p, _ in methods("cnn_align_track")(r, noisy)])
    elif corrector:
        smap = load_map(ds.map_path)
        renderer = renderer_for_map(smap)
        estimate = RenderAndCorrect(ds, corrector, renderer, road_prior(smap), recipe.iterations)
    return built_and_saved(
        lambda progress: PoseSequences.simulate(rounds, estimate, total, recipe.train.seed, source, progress=progress),
        total * len(rounds), f"measuring drives ({source})", "drive", recipe.show_progress,
        renderer.release if renderer else None, cache)
