"""The one training loop every model uses: NAdam (the paper's optimiser), seeded, a progress bar, a
checkpoint every `validate_every` steps that a later run resumes from, and the best weights by the
validation figure kept apart. Batches come from batch_at(step), so a resumed run sees exactly the
batches an uninterrupted one would have.

Under torchrun (WORLD_SIZE > 1) every process draws the same global batch and trains on its share of it,
DistributedDataParallel averaging the gradients (gloo on the CPU, NCCL on CUDA): the same steps as one
process with that global batch. Rank 0 alone shows progress and writes the checkpoint."""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from torch import nn
from tqdm import tqdm

from ..devices import on_device, resolve_device


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 10_000
    lr: float = 1e-3                 # the paper's NAdam learning rate
    final_lr_fraction: float = 0.05  # cosine decay to lr x this by the last step (sub-pixel poses need it)
    validate_every: int = 500
    seed: int = 0
    threads: int = 0                 # 0: every core
    device: str = "cpu"              # devices.resolve_device's names; under torchrun cuda means cuda:LOCAL_RANK

    def __post_init__(self) -> None:
        if self.steps < 1 or self.validate_every < 1 or not self.lr > 0 or not 0 < self.final_lr_fraction <= 1:
            raise ValueError(f"train config: steps, validate_every and lr must be positive and final_lr_fraction "
                             f"in (0, 1], got {asdict(self)}")

    def lr_at(self, step: int) -> float:
        f = self.final_lr_fraction
        return self.lr * (f + (1 - f) * 0.5 * (1 + math.cos(math.pi * step / self.steps)))


@dataclass
class TrainResult:
    step: int                                    # steps done (all of them unless stopped)
    best_step: int
    best_validation: float                       # lower is better
    history: list[tuple[int, float, float]] = field(default_factory=list)   # (step, train loss, validation)
    resumed_at: int = 0                          # the checkpoint's step this run started from

    @property
    def steps_this_run(self) -> int:
        return self.step - self.resumed_at


@dataclass
class TrainedModel:
    """What a recipe (core/training/recipes) returns: the best weights, their sidecar and the figures to print."""

    stem: str
    path: Path                    # where its weights go (written by the caller: rank 0 only)
    state: dict
    sidecar: dict
    figures: dict
    result: TrainResult


@dataclass(frozen=True)
class Ranks:
    """This process's place among torchrun's (rank 0 of 1 without it)."""

    rank: int = 0
    world: int = 1

    @classmethod
    def join(cls, device: torch.device) -> Ranks:
        """Join torchrun's process group when WORLD_SIZE says there is one."""
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world <= 1:
            return cls()
        import torch.distributed as dist

        if not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        return cls(dist.get_rank(), dist.get_world_size())

    def share(self, batch):
        """This rank's contiguous share of a global batch (dicts, lists, tuples of tensors; each tensor whose
        first dimension is the batch's is split, the rest kept whole)."""
        if self.world == 1:
            return batch
        size = _batch_size(batch)
        if size % self.world:
            raise ValueError(f"a global batch of {size} does not split into {self.world} equal shares: make "
                             "--batch-size a multiple of the processes")
        return _split(batch, size, self.rank, self.world)


def _batch_size(batch) -> int:
    if isinstance(batch, torch.Tensor):
        return len(batch)
    values = batch.values() if isinstance(batch, dict) else batch
    return next(_batch_size(v) for v in values if isinstance(v, (torch.Tensor, dict, list, tuple)))


def _split(batch, size: int, rank: int, world: int):
    if isinstance(batch, torch.Tensor):
        return batch.tensor_split(world)[rank] if batch.dim() and len(batch) == size else batch
    if isinstance(batch, dict):
        return {k: _split(v, size, rank, world) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(_split(v, size, rank, world) for v in batch)
    return batch


def train(model: nn.Module, batch_at: Callable[[int], object], loss_of: Callable[[nn.Module, object], torch.Tensor],
          validate: Callable[[nn.Module], float], config: TrainConfig, checkpoint: Path,
          show_progress: bool = True) -> tuple[TrainResult, dict[str, torch.Tensor]]:
    """Train (resuming from `checkpoint` when it exists); the result and the best weights (a state dict), on
    config.device, and under torchrun on every process's share of each batch. validate(model) gets the model
    on that device (devices.on_device moves its batches)."""
    if config.threads:
        torch.set_num_threads(config.threads)
    device = resolve_device(config.device)
    ranks = Ranks.join(device)
    if ranks.world > 1 and device.type == "cuda":
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    torch.manual_seed(config.seed)
    model.to(device)
    net = nn.parallel.DistributedDataParallel(model) if ranks.world > 1 else model
    opt = torch.optim.NAdam(model.parameters(), lr=config.lr)
    result = TrainResult(0, 0, math.inf)
    best = _cpu_copy(model)
    checkpoint = Path(checkpoint)
    if checkpoint.is_file():
        state = torch.load(checkpoint, weights_only=True, map_location="cpu")     # into the model: on its device
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        best = state["best"]
        result = TrainResult(int(state["step"]), int(state["best_step"]), float(state["best_validation"]),
                             [tuple(h) for h in state["history"].tolist()], resumed_at=int(state["step"]))
    bar = tqdm(total=config.steps, initial=result.step, desc="train", unit="step",
               disable=None if show_progress and ranks.rank == 0 else True)
    model.train()
    running = []
    for step in range(result.step, config.steps):
        torch.manual_seed(config.seed * 1_000_003 + step)          # dropout & co. the same after a resume
        for group in opt.param_groups:
            group["lr"] = config.lr_at(step)
        loss = loss_of(net, on_device(ranks.share(batch_at(step)), device))
        opt.zero_grad()
        loss.backward()
        opt.step()
        running.append(loss.item())
        bar.update(1)
        if (step + 1) % config.validate_every == 0 or step + 1 == config.steps:
            model.eval()
            with torch.no_grad():
                score = float(validate(model))
            model.train()
            result.history.append((step + 1, sum(running) / len(running), score))
            running.clear()
            if score < result.best_validation:
                result.best_step, result.best_validation = step + 1, score
                best = _cpu_copy(model)
            result.step = step + 1
            bar.set_postfix(loss=f"{result.history[-1][1]:.3g}", val=f"{score:.3g}", best=result.best_step)
            if ranks.rank == 0:
                _save(checkpoint, model, opt, best, result)
    bar.close()
    model.to("cpu")               # what callers do with it next (save, evaluate) they do on the CPU
    return result, best


def _cpu_copy(model: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().to("cpu", copy=True) for k, v in model.state_dict().items()}


def built_and_saved(build: Callable, total: int, desc: str, unit: str, show_progress: bool, release: Callable | None,
                    path: Path):
    """build(progress) under a progress bar of `total` units, release() after it whatever happens, the result
    saved to `path` by rank 0 (torchrun's others computed the same: one writer) and returned."""
    try:
        with tqdm(total=total, desc=desc, unit=unit, disable=None if show_progress else True) as bar:
            made = build(bar.update)
    finally:
        if release is not None:
            release()
    if is_main_process():
        made.save(path)
    return made


def is_main_process() -> bool:
    """True but in torchrun's processes of rank > 0 (which train and leave the writing to rank 0)."""
    return int(os.environ.get("RANK", "0")) == 0


def _save(path: Path, model: nn.Module, opt: torch.optim.Optimizer, best: dict, result: TrainResult) -> None:
    """Written to a temporary file and renamed: a run stopped mid-write leaves the previous checkpoint."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".partial")
    torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "best": best, "step": result.step,
                "best_step": result.best_step, "best_validation": result.best_validation,
                "history": torch.tensor(result.history, dtype=torch.float64).reshape(-1, 3)}, tmp)
    tmp.replace(path)
